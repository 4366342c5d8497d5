"""The ``.prt`` file: everything ``render`` and ``view`` need, in one self-describing, versioned file.

Format: a Zarr v3 hierarchy stored in a zip file (``zarr.storage.ZipStore``). Why Zarr in a zip: a single
portable file; arrays are chunked (the transport by vertex blocks, a compressed transport's vectors by cluster
blocks), so a reader opens the metadata and geometry without reading the transport, and reads transport blocks
on demand. Every array carries a sha256 in
the root metadata, so a tampered or truncated file is detected. The zip's own CRC-32 catches damaged members.
Readers need nothing beyond ``zarr`` (or any Zarr v3 implementation plus ``zipfile``).

Where an object's arrays are (from version 8): each object's ``meta["arrays"]`` maps every array name below
(``factor/light_maps``, ``transport/index``, ``textures/0``, …) to where it is stored:

- a path ``shared/<sha256 prefix>``: the array itself, stored once for every object that holds it alike (the
  factorization, BRDF tables and view maps of a material; a texture);
- ``[packed/<name>/<g>, a, b]``: rows ``a:b`` of an array that holds, one after another, the rows of every object
  whose array ``name`` has the same dtype and trailing shape (:data:`PACKED`: the per-vertex arrays, and the
  clusters of ``cpca/basis_*``). A scene of many objects is then a few arrays, not a few per object.

The names are the layout's below with ``objects/<i>/`` dropped; version 7 and older files stored every array at
``objects/<i>/<name>``.

Layout (by name)::

    /                       attrs: format = "allfreq.prt", version, library, settings, stats, scene, objects,
                                   hashes {stored array path: sha256}
    geometry/vertices       (V, 3) float32     world-space positions
    geometry/normals        (V, 3) float32     unit shading normals
    geometry/tangents       (V, 3) float32     unit tangents (conventions.md, "Local shading frame")
    geometry/faces          (F, 3) int32       indices into the vertices
    geometry/uvs            (V, 2) float32     texture coordinates (conventions.md), only when an object is textured
    geometry/colors         (V, 3) float32     vertex-colour factors of the base colour (glTF COLOR_0 / its mean;
                                               1 elsewhere), only when an object has vertex colours
    geometry/handedness     (V,) int8          a normal map's bitangent sign (glTF TANGENT.w; allfreq.normalmap),
                                               only when an object has one
    objects/<i>/textures/<j>  (H, W, 3) uint8, uint16, float16 or float32: texture j's texels as its file held
                                  them (lossless, zstd); its addressing, filtering and role in the object's
                                  meta["textures"][j] (allfreq.texture.Texture.meta)
    objects/<i>/factor/light_maps, view_maps, singular_values, header   (allfreq.factor.Factorization)
    objects/<i>/transport/index   (V_i, K_i, N_i) uint16 (uint32 when 6 n² > 65536, or 12 n² with bounces)   flat
                                  Haar indices, ascending; with --bounces 1, an index 6 n² + j is bounce
                                  coefficient j (applied to the full environment, blurred, times the tint)
    objects/<i>/transport/value   (V_i, K_i, N_i) float16, or int8 with storage "q8"
    objects/<i>/cpca/labels, weights, weight_scale, basis_index, basis_value, value_scale   --compress cpca, in
                                  place of the transport's index and value: (V_i,) int32 clusters, (V_i, K_i, B)
                                  int8 weights (times their cluster's (C, K_i, B) float32 weight_scale), and each
                                  cluster's mean and B vectors, (C, K_i, B + 1, J) uint16 indices and int8 values
                                  q (sign(q) (q / 127)² times their vector's (C, K_i, B + 1) float32 value_scale,
                                  its largest magnitude) (allfreq.compress;
                                  meta["compress"] holds cluster, basis, keep, clusters and error); a version 8
                                  file's weights and values are float16, with no scales
    objects/<i>/transport/scale   (V_i, K_i) float32  (q8 only: value = int8 / 127 · scale)
    objects/<i>/transport/energy  (V_i, K_i) float16  fraction of each vector's energy that was kept (float32
                                  before version 9)
    objects/<i>/transport/visibility  (V_i, 6 c² / 8) uint8   split glossy mode, objects with sharp lights only:
                                  visibility bits on a 6 × c × c cube, c = settings.vis_cube (conventions.md)
    objects/<i>/factor/brdf_table (N_HALF, N_DIFF, N_PHI, 3) float32   the same objects: the tabulated BRDF
                                  (allfreq.brdftable)
    objects/<i>/transport/bounce_tint (V_i, K_i, 3) float16   --bounces 1 only: RGB tint of the bounce part
    objects/<i>/factor/part_view_maps (P, K_i, R, R, 3) float32   objects with colour parts (meta["parts"], tail
                                  "split"; allfreq.brdf.parts): each part's view maps over the shared light maps
    objects/<i>/factor/part_tables (P, N_HALF, N_DIFF, N_PHI, 3) float32   the same objects where they take the
                                  sharp lights: each part's tabulated BRDF

Unused slots of a transport row hold index 0 and value 0: they add nothing to a dot product.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._fileutil import atomic_path, require_file
from .errors import FormatError
from .factor import Factorization
from .scene import SceneEnvironment
from .texture import Texture, has_vertex_colours

__all__ = ["PRT_FORMAT", "PRT_VERSION", "legacy_spec", "write_prt", "read_prt", "PRTFile", "ObjectData", "sha256_array",
           "spec_text", "dequantize"]

PRT_FORMAT = "allfreq.prt"
PRT_VERSION = 9
#: Versions this reader accepts: 1 is version 2 without bounce coefficients (no ``bounce_tint`` arrays); 2 is
#: version 3 without textures; 3 is version 4 without vertex colours (``geometry/colors``); 4 is version 5 whose
#: ``plastic`` materials had the Lambertian diffuse part (read as ``coating = "none"``, :func:`legacy_spec`) and no
#: colour parts; 5 is version 6 without normal and bump maps (textures of role ``normal``, ``bump`` and
#: ``geometry/handedness``); 6 is version 7 without compressed transports (``objects/<i>/cpca``); 7 is version 8
#: with every array at ``objects/<i>/<name>`` (no ``shared/`` or ``packed/`` arrays, no ``meta["arrays"]``); 8 is
#: version 9 with float16 compressed weights and values (no ``cpca/weight_scale`` or ``cpca/value_scale``) and
#: float32 energies.
READABLE_VERSIONS = (1, 2, 3, 4, 5, 6, 7, 8, 9)


def legacy_spec(spec: dict[str, Any], version: int) -> dict[str, Any]:
    """A material spec of a file of ``version`` as this allfreq reads it: before version 5, ``plastic`` was a
    Lambertian diffuse part under the lobe (``coating = "none"``, :mod:`allfreq.brdf.plastic`)."""
    if version < 5 and spec.get("type") == "plastic" and "coating" not in spec:
        return dict(spec) | {"coating": "none"}
    return spec


def spec_text(spec: dict[str, Any]) -> str:
    """A material spec as the ``type:key=value`` text that ``--material`` takes (RGB in brackets)."""

    def fmt(v: Any) -> str:
        if isinstance(v, dict):  # a nested material (a blend's)
            return "{" + spec_text(v) + "}"
        if isinstance(v, (list, tuple)):
            return "[" + ",".join(fmt(x) for x in v) + "]"
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    items = [(k, v) for k, v in spec.items() if k != "type"]
    return str(spec.get("type", "?")) + (":" + ",".join(f"{k}={fmt(v)}" for k, v in items) if items else "")


def _vec(v) -> str:
    return "(" + ", ".join(f"{float(x):.3g}" for x in v) + ")"


def sha256_array(a: np.ndarray) -> str:
    """sha256 of an array's dtype, shape and C-order bytes."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.reshape(-1).view(np.uint8))  # the bytes in place (tobytes would copy the whole array)
    return h.hexdigest()


def dequantize(value: np.ndarray, scale: np.ndarray | None) -> np.ndarray:
    """Transport values as float32: float16 as stored, or int8 × scale / 127 for the q8 storage."""
    if value.dtype == np.int8:
        return value.astype(np.float32) * (np.asarray(scale, dtype=np.float32)[..., None] / 127.0)
    return value.astype(np.float32)


@dataclass
class ObjectData:
    """One object of a ``.prt`` file: metadata, factorization and compressed transport (numpy arrays)."""

    meta: dict[str, Any]
    factorization: Factorization
    index: np.ndarray  # (V_i, K_i, N)
    value: np.ndarray  # (V_i, K_i, N) float16 or int8
    scale: np.ndarray | None  # (V_i, K_i) or None
    energy: np.ndarray  # (V_i, K_i)
    #: ``split`` glossy mode only: visibility bits ``(V_i, 6 c² / 8)`` uint8 on a ``6 × c × c`` cube (c =
    #: ``settings["vis_cube"]``) and the tabulated BRDF ``(N_HALF, N_DIFF, N_PHI, 3)`` (allfreq.brdftable)
    visibility: np.ndarray | None = None
    brdf_table: np.ndarray | None = None
    #: ``--bounces 1`` only: ``(V_i, K_i, 3)`` float16 RGB tint of the bounce coefficients (indices ``>= 6 n²``,
    #: applied to the full environment; allfreq.bounce)
    tint: np.ndarray | None = None
    #: the object's textures (:class:`allfreq.texture.Texture`), from version 3
    textures: list = field(default_factory=list)
    #: from version 5, an object with colour parts (``meta["parts"]``, :attr:`parts`) that takes the sharp lights:
    #: each part's tabulated BRDF ``(P, N_HALF, N_DIFF, N_PHI, 3)`` float32 (``brdf_table`` is their sum at the
    #: material's own colour)
    part_tables: np.ndarray | None = None
    #: from version 7, ``--compress cpca``: the clustered PCA of the transport (:class:`allfreq.compress.CPCA`);
    #: ``index`` and ``value`` are then ``(V_i, K_i, 0)``
    cpca: Any = None

    @property
    def frame_texture(self) -> Texture | None:
        """Its normal or bump map (:mod:`allfreq.normalmap`), or None."""
        return next((t for t in self.textures if t.role in ("normal", "bump")), None)

    @property
    def parts(self):
        """The object's colour parts (:class:`allfreq.brdf.parts.ColourParts`), or None."""
        if "parts" not in self.meta:
            return None
        from .brdf.parts import ColourParts

        return ColourParts.from_meta(self.meta["parts"])

    def texture(self, role: str):
        """The object's texture of ``role`` (``base_color``, ``emission``) or None."""
        from .texture import first

        return first(self.textures, role)

    @property
    def bounces(self) -> int:
        """1 when the transport holds one-bounce coefficients (indices from ``6 n²`` on), else 0."""
        return 0 if self.tint is None else 1

    @property
    def sharp(self) -> bool:
        """Whether the object takes the sharp lights (split glossy mode, isotropic non-diffuse material)."""
        return self.visibility is not None and self.brdf_table is not None

    @property
    def terms(self) -> int:
        return int(self.index.shape[1])

    @property
    def stored_index(self) -> np.ndarray:
        """The Haar indices the transport stores: the rows' ``(V_i, K_i, N)``, or a compressed object's cluster
        vectors' ``(C, K_i, B + 1, J)`` (what the page packs, one coefficient a texel)."""
        return self.index if self.cpca is None else self.cpca.basis_index

    def values_f32(self) -> np.ndarray:
        return dequantize(self.value, self.scale)


@dataclass
class PRTFile:
    """A ``.prt`` file read into memory."""

    path: Path
    attrs: dict[str, Any]
    vertices: np.ndarray
    normals: np.ndarray
    tangents: np.ndarray
    faces: np.ndarray
    objects: list[ObjectData]
    #: ``(V, 2)`` float32 texture coordinates (conventions.md), where an object is textured (else None)
    uvs: np.ndarray | None = None
    #: ``(V, 3)`` float32 vertex-colour factors (:attr:`allfreq.mesh.Mesh.colors`; 1 where an object has none),
    #: where an object has vertex colours (else None)
    colors: np.ndarray | None = None
    #: ``(V,)`` float32 ±1 normal-map handedness (:attr:`allfreq.mesh.Mesh.handedness`), where an object has one
    handedness: np.ndarray | None = None

    @property
    def settings(self) -> dict[str, Any]:
        return self.attrs["settings"]

    @property
    def stats(self) -> dict[str, Any]:
        return self.attrs["stats"]

    @property
    def cube(self) -> int:
        return int(self.settings["cube"])

    def summary(self) -> list[str]:
        """Lines that ``allfreq info`` prints."""
        s, st, a = self.settings, self.stats, self.attrs
        size = self.path.stat().st_size
        lines = [
            f"file          {self.path} ({size / 1e6:.2f} MB, {PRT_FORMAT} v{a['version']}, "
            f"allfreq {a['library']})",
            f"scene         {a['scene']['source']} (sha256 {a['scene']['hash'][:12]}…)",
            f"geometry      {self.vertices.shape[0]} vertices, {self.faces.shape[0]} faces, "
            f"{len(self.objects)} object(s)",
            f"transport     cube 6×{s['cube']}×{s['cube']}, keep {s['keep']} coefficients per vector, "
            f"supersample {s['supersample']}×{s['supersample']}, storage {s['storage']}, "
            f"backend {st.get('backend', s['backend'])}",
        ]
        lines.insert(4, f"glossy        {s.get('glossy', 'separable')}: " + (
            f"non-negative factorization, sharp lights shaded with the tabulated BRDF and visibility bits on "
            f"6×{s['vis_cube']}×{s['vis_cube']} ({s.get('sharp_objects', 'glossy')} objects, budget "
            f"{s.get('budget', 'add')})" + ("; near-mirror objects shade their lobe's window per pixel"
                                            if s.get("glossy") == "lobe" else "")
            if s.get("glossy") in ("split", "lobe") else "K-term SVD (Wang et al. 2004)"))
        if int(s.get("bounces", 0)):
            lines.insert(5, f"bounces       1 ({s.get('bounce_rays', '?')} rays per vertex): the bounce adds "
                            f"{100 * float(st.get('bounce_energy', 0.0)):.1f}% to the direct light under a uniform "
                            "white environment (view-averaged); bounce coefficients see the full environment, blurred "
                            "at run time (render --bounce-blur, default 4°)"
                            + (f", weighted ×{float(s['bounce_weight']):g} in the selection of objects with sharp "
                               "lights" if float(s.get("bounce_weight", 1.0)) != 1.0
                               and s.get("glossy") in ("split", "lobe") else ""))
        else:
            lines.insert(5, "bounces       0 (direct light only)")
        for o in self.objects:
            m = o.meta
            lines.append(
                f"  object {m['name']:<10} {m['vertex_count']} vertices"
                + (f" (refined from {m['input_vertices']})" if m.get("input_vertices", m["vertex_count"])
                   != m["vertex_count"] else "")
                + f", K = {o.terms} (of {s['terms']} asked"
                + (", raised for an anisotropic lobe" if o.terms > int(s["terms"]) else "")
                + f", {m.get('factor_method', 'svd')}, fit error "
                f"{100 * float(m.get('factor_error', 0.0)):.1f}% of the sampled BRDF"
                + ("; the sharp lights read the full BRDF" if o.sharp else "")
                + f"), N = {m['keep'] if o.cpca is not None else o.index.shape[2]} coefficients, "
                f"{'sharp lights' if o.sharp else 'PRT only'}"
                + (f", lobe window {math.degrees(float(m['lobe_window'])):.1f}° (its tail in the transport)"
                   if float(m.get("lobe_window", 0.0)) > 0 else "") + ", energy kept "
                + ("(of the joint direct + bounce vector) " if o.bounces else "") + "mean "
                f"{100 * float(o.energy.mean()):.2f}% / min {100 * float(o.energy.min()):.2f}%")
            if o.cpca is not None:
                c = m["compress"]
                lines.append(
                    f"  {'':<17} compressed (cpca): {c['clusters']} clusters of ~{c['cluster']} vertices, "
                    f"{c['basis']} vectors a cluster and term, {c['keep']} coefficients a vector; "
                    f"{o.cpca.stored_nbytes / max(1, m['vertex_count']):.0f} bytes a vertex (rows: "
                    f"{c.get('rows_bytes', 0) / max(1, m['vertex_count']):.0f}); adds "
                    f"{100 * float(c.get('error', 0.0)):.2f}% to t under builtin:studio"
                    + (" (its smooth rest)" if o.sharp else ""))
            elif s.get("compress") == "auto":  # the default kept its rows: say why
                from .compress import AUTO_VERTICES

                lines.append(f"  {'':<17} rows, not compressed (--compress auto compresses objects from "
                             f"{AUTO_VERTICES:,} vertices)")
        lines.append("materials")
        for o in self.objects:
            m = o.meta
            src = " (--material)" if m.get("material_source") == "--material" else ""
            lines.append(f"  {m['name']:<16} {spec_text(m['material'])}{src}")
            for t in o.textures:
                lines.append(f"  {'':<16} texture: {t.describe(o.parts is not None)}")
            if o.parts is not None:
                cp = o.parts
                lines.append(f"  {'':<16} colour parts: {len(cp)} ({', '.join(w.describe() for w in cp.weights)}), "
                             f"the per-pixel terms at each pixel's colour; tail "
                             + ("split (each part its own view maps over the shared light maps)"
                                if cp.tail == "split" else "ratio (the material at the mean times texel / mean)"))
            if has_vertex_colours(self.colors, *m["vertex_range"]):
                lines.append(f"  {'':<16} vertex colours (COLOR_0): multiply the base colour per pixel, as factors "
                             "of the material's colour (their mean); exact for the diffuse part, like a ratio texture")
        scene = a.get("scene", {})
        if scene.get("environment"):
            own = SceneEnvironment.from_dict(scene["environment"]).describe()
            lines.append(f"environment   {own} (the scene's own: render's default without --env)")
        for i, v in enumerate(scene.get("views", [])):
            lines.append(f"{'views' if i == 0 else '':<14}{v['name']}: origin {_vec(v['origin'])} → target "
                         f"{_vec(v['target'])}, fov {v['fov']:.1f}°, {v['width']}x{v['height']}"
                         + (" (render's default)" if i == 0 else ""))
        if st.get("refine_passes"):
            lines.append(f"refinement    {st['input_vertices']} input vertices refined to {self.vertices.shape[0]} "
                         f"in {st['refine_passes']} pass(es) (--refine auto, threshold {s.get('refine_threshold')})")
        lines.append(
            f"precompute    {st['time_s']:.1f} s, {st['rays']:,} rays, {st['rays_per_s'] / 1e6:.2f} Mrays/s"
            + (f" (casting them {st['ray_s']:.1f} s of the {st['wall_s']:.1f} s wall time), " if st.get("ray_s")
               else ", ")
            + (f"peak memory about {st['peak_memory_mb_estimate'] / 1e3:.2f} GB (the estimate; "
               f"chunks {st['chunk_memory_mb']:.0f} MB), " if st.get("peak_memory_mb_estimate")
               else f"peak chunk memory {st['chunk_memory_mb']:.0f} MB, ")
            + f"transport {st['transport_bytes'] / 1e6:.2f} MB")
        if st.get("cluster"):
            c = st["cluster"]
            lines.append(f"cluster       Dask at {c['scheduler']}, {c['workers']} worker(s), {c['chunks']} chunks; "
                         f"{c['bytes_sent'] / 1e6:.1f} MB of pass contexts sent to each worker, "
                         f"{c['bytes_back'] / 1e6:.1f} MB of chunks back")
        if "quantization_error" in st:
            lines.append(f"quantization  relative L2 error of stored values {100 * st['quantization_error']:.3f}%")
        return lines


#: An object's arrays stored by rows (their first axis its vertices, or its clusters for ``cpca/basis_*``): every
#: object's rows of the same name, dtype and trailing shape one after another in one array ``packed/<name>/<g>``,
#: so a scene of many objects is a few arrays (issue 41: 1,000 objects were 10,000 arrays, 66 s of writing).
PACKED = ("transport/index", "transport/value", "transport/energy", "transport/scale", "transport/visibility",
          "transport/bounce_tint", "cpca/labels", "cpca/weights", "cpca/weight_scale", "cpca/basis_index",
          "cpca/basis_value", "cpca/value_scale")
#: Of those, the ones stored in blocks of ``chunk_vertices`` rows (a reader can take a vertex block alone; the
#: clusters' vectors a block of clusters, so the write never encodes one whole: a 2M mesh's are 288 MB an array).
CHUNKED = ("transport/index", "transport/value", "transport/visibility", "transport/bounce_tint", "cpca/weights",
           "cpca/basis_index", "cpca/basis_value")


def _write_array(group, name: str, data: np.ndarray, chunks: tuple[int, ...] | None, hashes: dict, path: str):
    """One array (zarr's default zstd compression) and its sha256. Blosc-LZ4 was measured too: it saves 2% of
    a precomputation's wall time for a 30% larger file, so the default stays."""
    arr = group.create_array(name, shape=data.shape, dtype=data.dtype, chunks=chunks or data.shape or (1,))
    arr[...] = data
    hashes[path] = sha256_array(data)


def _object_arrays(obj: dict[str, Any]) -> dict[str, np.ndarray]:
    """An object's arrays by their names in the file (``factor/…``, ``transport/…``, ``cpca/…``, ``textures/<j>``)."""
    out = {f"factor/{k}": a for k, a in obj["factorization"].to_arrays().items()}
    if obj.get("cpca") is None:
        out["transport/index"], out["transport/value"] = obj["index"], obj["value"]
    else:  # the clusters' vectors and the vertices' weights (allfreq.compress)
        out.update({f"cpca/{k}": a for k, a in obj["cpca"].to_arrays().items()})
    out["transport/energy"] = np.asarray(obj["energy"], dtype=np.float16)  # a diagnostic (info): 3 digits
    if obj.get("scale") is not None:
        out["transport/scale"] = np.asarray(obj["scale"], dtype=np.float32)
    if obj.get("visibility") is not None:
        out["transport/visibility"] = obj["visibility"]
        out["factor/brdf_table"] = np.asarray(obj["brdf_table"], dtype=np.float32)
    if obj.get("part_tables") is not None:
        out["factor/part_tables"] = np.asarray(obj["part_tables"], dtype=np.float32)
    if obj.get("tint") is not None:
        out["transport/bounce_tint"] = np.asarray(obj["tint"], dtype=np.float16)
    for j, tex in enumerate(obj.get("textures") or []):
        out[f"textures/{j}"] = tex.texels
    return out


def _row_blocks(members: list[np.ndarray], rows: int):
    """The members' rows one after another, in blocks of ``rows`` (the last one shorter): each block fills whole
    zarr chunks, so none is read back and written again."""
    buf: list[np.ndarray] = []
    have = 0
    for a in members:
        pos = 0
        while pos < a.shape[0]:
            take = min(rows - have, a.shape[0] - pos)
            buf.append(a[pos:pos + take])
            have, pos = have + take, pos + take
            if have == rows:
                yield buf[0] if len(buf) == 1 else np.concatenate(buf)
                buf, have = [], 0
    if have:
        yield buf[0] if len(buf) == 1 else np.concatenate(buf)


def _write_packed(root, path: str, members: list[np.ndarray], chunk_rows: int | None, hashes: dict) -> None:
    """Members of one dtype and trailing shape, their rows one after another, written a block at a time and
    hashed as they go (the sha256 of :func:`sha256_array` of the whole, never built in memory)."""
    tail, dtype = members[0].shape[1:], members[0].dtype
    total = sum(a.shape[0] for a in members)
    shape = (total,) + tail
    rows = max(1, min(chunk_rows or total, total))
    arr = root.create_array(path, shape=shape, dtype=dtype, chunks=(rows,) + tail if all(tail) else shape)
    h = hashlib.sha256(f"{np.dtype(dtype).str}{shape}".encode())
    start = 0
    for block in _row_blocks(members, rows):
        block = np.ascontiguousarray(block)
        arr[start:start + block.shape[0]] = block
        h.update(block.reshape(-1).view(np.uint8))
        start += block.shape[0]
    hashes[path] = h.hexdigest()


def write_prt(path: str | os.PathLike, attrs: dict[str, Any], geometry: dict[str, np.ndarray],
              objects: list[dict[str, Any]], chunk_vertices: int = 4096) -> dict[str, Any]:
    """Write a ``.prt`` file atomically.

    Returns the full root attributes as written (with ``format``, ``version``, ``objects`` and ``hashes``).

    Parameters
    ----------
    attrs : dict
        Root attributes except ``format``, ``version`` and ``hashes`` (added here).
    geometry : dict
        ``vertices``, ``normals``, ``tangents``, ``faces`` (and ``uvs``, ``colors``, ``handedness`` where any).
    objects : list of dict
        Each with ``meta`` (dict), ``factorization`` (Factorization), ``index``, ``value``, ``scale`` (or None),
        ``energy`` arrays, and the optional ones of :class:`ObjectData`. An array that several objects hold
        alike (a material's factorization and tables, a texture) is stored once (``shared/``); the per-vertex
        arrays of every object are packed into a few (:data:`PACKED`). Each object's ``meta["arrays"]`` says
        where its arrays are. A per-vertex array may be any object with ``shape``, ``dtype`` and row slices
        ``a[i:j]``: it is read a block at a time.
    """
    import zarr

    out = Path(path)
    hashes: dict[str, str] = {}
    with tempfile.TemporaryDirectory(dir=out.parent if out.parent.is_dir() else None, prefix=".prt-") as tmpdir:
        tree = Path(tmpdir) / "tree"
        root = zarr.open_group(zarr.storage.LocalStore(str(tree)), mode="w")
        g = root.create_group("geometry")
        _write_array(g, "vertices", geometry["vertices"].astype(np.float32), None, hashes, "geometry/vertices")
        _write_array(g, "normals", geometry["normals"].astype(np.float32), None, hashes, "geometry/normals")
        _write_array(g, "tangents", geometry["tangents"].astype(np.float32), None, hashes, "geometry/tangents")
        _write_array(g, "faces", geometry["faces"].astype(np.int32), None, hashes, "geometry/faces")
        if geometry.get("uvs") is not None:
            _write_array(g, "uvs", np.asarray(geometry["uvs"], dtype=np.float32), None, hashes, "geometry/uvs")
        if geometry.get("colors") is not None:
            _write_array(g, "colors", np.asarray(geometry["colors"], dtype=np.float32), None, hashes,
                         "geometry/colors")
        if geometry.get("handedness") is not None:
            _write_array(g, "handedness", np.where(np.asarray(geometry["handedness"]) < 0, -1, 1).astype(np.int8),
                         None, hashes, "geometry/handedness")
        metas: list[dict[str, Any]] = []
        shared: dict[str, str] = {}  # sha256 -> its path
        packs: dict[tuple, list[tuple[int, np.ndarray]]] = {}  # (name, dtype, trailing shape) -> (object, rows)
        sg = root.create_group("shared")
        for i, obj in enumerate(objects):
            refs: dict[str, Any] = {}
            for name, arr in _object_arrays(obj).items():
                if not (name in PACKED and hasattr(arr, "shape") and hasattr(arr, "dtype")):
                    arr = np.asarray(arr)  # a packed array may come as any rows with a shape and slices
                if name in PACKED:
                    packs.setdefault((name, arr.dtype.str, arr.shape[1:]), []).append((i, arr))
                    continue
                digest = sha256_array(arr)
                if digest not in shared:
                    shared[digest] = f"shared/{digest[:24]}"
                    _write_array(sg, digest[:24], np.ascontiguousarray(arr), None, hashes, shared[digest])
                refs[name] = shared[digest]
            metas.append(dict(obj["meta"]) | {"arrays": refs})
        count: dict[str, int] = {}
        for (name, _, _), members in packs.items():
            where = f"packed/{name}/{count.setdefault(name, 0)}"
            count[name] += 1
            _write_packed(root, where, [a for _, a in members], chunk_vertices if name in CHUNKED else None, hashes)
            start = 0
            for i, a in members:
                metas[i]["arrays"][name] = [where, start, start + int(a.shape[0])]
                start += int(a.shape[0])
        full = dict(attrs)
        full.update({"format": PRT_FORMAT, "version": PRT_VERSION, "objects": metas, "hashes": hashes})
        root.attrs.update(json.loads(json.dumps(full)))
        with atomic_path(out) as tmp:
            with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
                for f in sorted(tree.rglob("*")):
                    if f.is_file():
                        zf.write(f, f.relative_to(tree).as_posix())
        shutil.rmtree(tree, ignore_errors=True)
    return json.loads(json.dumps(full))


def _read(group, path: str, hashes: dict, verify: bool, where: str) -> np.ndarray:
    try:
        data = np.asarray(group[path][...])
    except KeyError:
        raise FormatError(f"{where}: missing array {path!r} (truncated or not written by allfreq)") from None
    except Exception as exc:  # a codec (zstd) or zip error on damaged bytes
        raise FormatError(f"{where}: array {path!r} cannot be decoded (damaged or tampered: "
                          f"{type(exc).__name__})") from None
    if verify:
        expect = hashes.get(path)
        if expect is None or sha256_array(data) != expect:
            raise FormatError(f"{where}: array {path!r} does not match its recorded hash (damaged or tampered)")
    return data


class _Arrays:
    """An open file's arrays by object and name: where version 8 put them (``meta["arrays"]``: a shared path or
    ``[packed path, first row, end row]``), or at ``objects/<i>/<name>`` in older files. Each stored array is read
    (and its hash checked) once, however many objects share or pack into it."""

    def __init__(self, root, hashes: dict, verify: bool, where: str, version: int) -> None:
        self.root, self.hashes, self.verify, self.where, self.version = root, hashes, verify, where, version
        self._cache: dict[str, np.ndarray] = {}

    def stored(self, path: str) -> np.ndarray:
        if path not in self._cache:
            self._cache[path] = _read(self.root, path, self.hashes, self.verify, self.where)
        return self._cache[path]

    def ref(self, i: int, meta: dict, name: str):
        """Where object ``i``'s array ``name`` is (a path, or ``(path, a, b)``), or None if it has none."""
        if self.version < 8:
            path = f"objects/{i}/{name}"
            return path if path in self.hashes else None
        ref = meta.get("arrays", {}).get(name)
        return ref if ref is None or isinstance(ref, str) else tuple(ref)

    def has(self, i: int, meta: dict, name: str) -> bool:
        return self.ref(i, meta, name) is not None

    def get(self, i: int, meta: dict, name: str) -> np.ndarray:
        ref = self.ref(i, meta, name)
        if ref is None:
            raise FormatError(f"{self.where}: object {i} has no array {name!r} (truncated or not written by allfreq)")
        if isinstance(ref, str):
            return self.stored(ref)
        path, a, b = ref
        whole = self.stored(str(path))
        if not 0 <= int(a) <= int(b) <= whole.shape[0]:
            raise FormatError(f"{self.where}: object {i}'s rows {a}:{b} of {path!r} are out of its range")
        return whole[int(a):int(b)]

    def get_opt(self, i: int, meta: dict, name: str) -> np.ndarray | None:
        return self.get(i, meta, name) if self.has(i, meta, name) else None


def _read_cpca(arrays: _Arrays, i: int, meta: dict, shape: tuple, cube: int):
    """Object ``i``'s :class:`allfreq.compress.CPCA`, its shapes checked against its ``(V_i, K_i)``."""
    from .compress import CPCA

    where = arrays.where
    got = {k: arrays.get(i, meta, f"cpca/{k}") for k in ("labels", "weights", "basis_index", "basis_value")}
    got |= {k: a for k in ("weight_scale", "value_scale") if (a := arrays.get_opt(i, meta, f"cpca/{k}")) is not None}
    c = meta["compress"]
    w, bi = got["weights"], got["basis_index"]
    if (got["labels"].shape != shape[:1] or w.shape != tuple(shape) + (int(c["basis"]),)
            or bi.shape[1:] != (shape[1], int(c["basis"]) + 1, int(c["keep"]))
            or got["basis_value"].shape != bi.shape
            or (bi.size and int(bi.max()) >= 12 * cube * cube)):
        raise FormatError(f"{where}: object {i}'s compressed transport has the wrong shape or indices")
    try:
        return CPCA.from_arrays(got, 6 * cube * cube, c)
    except ValueError as exc:
        raise FormatError(f"{where}: object {i}'s compressed transport: {exc}") from None


def read_prt(path: str | os.PathLike, verify: bool = True) -> PRTFile:
    """Read a ``.prt`` file, checking format, version, shapes and (with ``verify``) every array's hash.

    Raises
    ------
    FormatError
        Not a .prt file, another format version, truncated, damaged or tampered.
    """
    import zarr

    p = require_file(path, ".prt file")
    where = str(p)
    if not zipfile.is_zipfile(p):
        raise FormatError(f"{where}: not a .prt file (not a zip container; truncated?)")
    try:
        with zipfile.ZipFile(p) as zf:
            bad = zf.testzip()
        if bad is not None:
            raise FormatError(f"{where}: member {bad!r} is damaged (CRC mismatch)")
        store = zarr.storage.ZipStore(str(p), mode="r")
        root = zarr.open_group(store, mode="r")
        attrs = dict(root.attrs)
    except FormatError:
        raise
    except Exception as exc:  # zipfile / zarr raise many types on garbage
        raise FormatError(f"{where}: not a readable .prt file ({type(exc).__name__}: {exc})") from None
    try:
        if attrs.get("format") != PRT_FORMAT:
            raise FormatError(f"{where}: not an allfreq .prt file")
        if attrs.get("version") not in READABLE_VERSIONS:
            raise FormatError(f"{where}: .prt format version {attrs.get('version')} "
                              f"(this allfreq reads version {PRT_VERSION}); precompute it again")
        hashes = attrs.get("hashes", {})
        geo = {k: _read(root, f"geometry/{k}", hashes, verify, where) for k in ("vertices", "normals", "tangents",
                                                                                "faces")}
        nv = geo["vertices"].shape[0]
        if geo["normals"].shape != (nv, 3) or geo["tangents"].shape != (nv, 3) or geo["faces"].shape[1:] != (3,):
            raise FormatError(f"{where}: geometry arrays have inconsistent shapes")
        objects = []
        version = int(attrs["version"])
        arrays = _Arrays(root, hashes, verify, where, version)
        n_cube = int(attrs["settings"]["cube"])
        facs: dict[tuple, Factorization] = {}  # objects of one material share its factorization (version 8)
        for i, meta in enumerate(attrs["objects"]):
            names = [k for k in ("light_maps", "view_maps", "singular_values", "header", "part_view_maps")
                     if k != "part_view_maps" or arrays.has(i, meta, f"factor/{k}")]
            refs = tuple(arrays.ref(i, meta, f"factor/{k}") for k in names)
            fac = facs.get(refs) if version >= 8 else None
            if fac is None:
                fac = Factorization.from_arrays({k: arrays.get(i, meta, f"factor/{k}") for k in names},
                                                f"{where} object {i}")
                fac.spec = legacy_spec(fac.spec, version)
                facs[refs] = fac
            meta["material"] = legacy_spec(meta["material"], version)
            energy = np.asarray(arrays.get(i, meta, "transport/energy"), dtype=np.float32)
            cpca = None
            if "compress" in meta:  # allfreq.compress: no rows, the clusters' vectors and the vertices' weights
                cpca = _read_cpca(arrays, i, meta, energy.shape, n_cube)
                index = np.zeros(energy.shape + (0,), dtype=np.uint16)
                value = np.zeros(energy.shape + (0,), dtype=np.float16)
            else:
                index = arrays.get(i, meta, "transport/index")
                value = arrays.get(i, meta, "transport/value")
            scale = arrays.get_opt(i, meta, "transport/scale")
            vis = table = None
            a, b = meta["vertex_range"]
            if arrays.has(i, meta, "transport/visibility"):
                vis = arrays.get(i, meta, "transport/visibility")
                table = arrays.get(i, meta, "factor/brdf_table")
                vc = int(attrs["settings"].get("vis_cube", 0))
                if vis.shape != (b - a, max(1, 6 * vc * vc // 8)) or table.ndim != 4 or table.shape[-1] != 3:
                    raise FormatError(f"{where}: object {i} visibility {vis.shape} or BRDF table {table.shape} "
                                      "has the wrong shape")
            k = fac.terms
            tint = arrays.get_opt(i, meta, "transport/bounce_tint")
            if tint is not None and tint.shape != (b - a, k, 3):
                raise FormatError(f"{where}: object {i} bounce tint {tint.shape} has the wrong shape")
            limit = 6 * n_cube * n_cube * (2 if tint is not None else 1)
            if index.size and int(index.max()) >= limit:
                raise FormatError(f"{where}: object {i} has transport indices beyond {limit - 1}")
            keep = 0 if cpca is not None else int(meta.get("keep", attrs["settings"]["keep_effective"]))
            if index.shape != (b - a, k, keep) or value.shape != index.shape:
                raise FormatError(f"{where}: object {i} transport shape {index.shape} does not match its "
                                  f"{b - a} vertices and {k} terms")
            textures = [Texture.from_meta(tm, arrays.get(i, meta, f"textures/{j}"))
                        for j, tm in enumerate(meta.get("textures", []))]
            ptab = arrays.get_opt(i, meta, "factor/part_tables")
            if ptab is not None:
                if table is None or ptab.shape[1:] != table.shape or "parts" not in meta \
                        or ptab.shape[0] != len(meta["parts"]["weights"]):
                    raise FormatError(f"{where}: object {i} part tables {ptab.shape} do not match its BRDF table")
            if "parts" in meta and fac.part_view_maps is None and meta["parts"].get("tail") == "split":
                raise FormatError(f"{where}: object {i} has colour parts but no part view maps (truncated?)")
            objects.append(ObjectData(meta, fac, index, value, scale, energy, vis, table, tint, textures, ptab, cpca))
        uvs = _read(root, "geometry/uvs", hashes, verify, where) if "geometry/uvs" in hashes else None
        if uvs is not None and uvs.shape != (nv, 2):
            raise FormatError(f"{where}: texture coordinates {uvs.shape} do not match the {nv} vertices")
        if uvs is None and any(o.textures for o in objects):
            raise FormatError(f"{where}: textured objects without texture coordinates (truncated?)")
        colors = _read(root, "geometry/colors", hashes, verify, where) if "geometry/colors" in hashes else None
        if colors is not None and colors.shape != (nv, 3):
            raise FormatError(f"{where}: vertex colours {colors.shape} do not match the {nv} vertices")
        hand = _read(root, "geometry/handedness", hashes, verify, where) if "geometry/handedness" in hashes else None
        if hand is not None and hand.shape != (nv,):
            raise FormatError(f"{where}: handedness {hand.shape} does not match the {nv} vertices")
    finally:
        store.close()
    return PRTFile(p, attrs, geo["vertices"], geo["normals"], geo["tangents"], geo["faces"], objects, uvs, colors,
                   None if hand is None else hand.astype(np.float32))
