"""Reading and writing images: OpenEXR, Radiance RGBE, PNG and JPEG, and tonemapping.

All functions work on linear RGB ``float32`` arrays shaped ``(H, W, 3)`` with row 0 at the top. LDR files
(PNG, JPEG) are sRGB-encoded; they are decoded to linear on reading and encoded on writing.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from ._fileutil import atomic_path, require_file
from .errors import FormatError, InputError, SpecError

__all__ = [
    "Image",
    "read_image",
    "write_image",
    "srgb_to_linear",
    "linear_to_srgb",
    "tonemap",
    "read_texels",
    "decode_texels",
    "HDR_SUFFIXES",
    "LDR_SUFFIXES",
]

HDR_SUFFIXES = (".exr", ".hdr", ".pic")
LDR_SUFFIXES = (".png", ".jpg", ".jpeg")
_EXR_MAGIC = b"\x76\x2f\x31\x01"


@contextlib.contextmanager
def _quiet_stderr():
    """Silence C libraries that print to file descriptor 2 (OpenEXR reports failures there)."""
    try:
        fd = os.dup(2)
    except OSError:  # pragma: no cover - no stderr
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(fd, 2)
            os.close(fd)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB EOTF (IEC 61966-2-1): encoded values in [0, 1] to linear."""
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """sRGB OETF: linear values (clipped to [0, 1]) to encoded values in [0, 1]."""
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055).astype(np.float32)


def tonemap(img: np.ndarray, exposure: float = 0.0, curve: str = "clamp") -> np.ndarray:
    """Linear radiance to 8-bit sRGB.

    Parameters
    ----------
    img : (H, W, 3) float
        Linear radiance.
    exposure : float
        Exposure in stops: values are scaled by ``2**exposure`` first.
    curve : {"clamp", "filmic"}
        ``clamp`` clips at 1; ``filmic`` applies the ACES fit of Narkowicz (2015).

    Returns
    -------
    (H, W, 3) uint8
    """
    x = np.asarray(img, dtype=np.float32) * np.float32(2.0**exposure)
    x = np.nan_to_num(x, nan=0.0, posinf=1e4, neginf=0.0)
    if curve == "filmic":
        x = np.maximum(x, 0.0)
        x = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)
    elif curve != "clamp":
        raise SpecError(f"unknown tonemap curve {curve!r} (allowed: clamp, filmic)")
    return np.round(linear_to_srgb(x) * 255.0).astype(np.uint8)


def auto_exposure(img: np.ndarray, weights: np.ndarray | None = None, key: float = 0.18) -> float:
    """Exposure (stops) that maps the log-average luminance of ``img`` to ``key`` (Reinhard's key value)."""
    y = 0.2126 * img[..., 0] + 0.7152 * img[..., 1] + 0.0722 * img[..., 2]
    y = np.maximum(y.astype(np.float64), 1e-6)
    w = np.ones_like(y) if weights is None else np.broadcast_to(weights, y.shape)
    logavg = np.exp(np.sum(w * np.log(y)) / max(np.sum(w), 1e-30))
    return float(np.log2(key / logavg))


def _check_rgb(a: np.ndarray, path: Path) -> np.ndarray:
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4):
        raise FormatError(f"{path}: unsupported image shape {a.shape}")
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    elif a.shape[2] == 2:  # grey + alpha
        a = np.repeat(a[..., :1], 3, axis=2)
    return a[..., :3]


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    with open(path, "rb") as fh:
        head = fh.read(4)
    if head != _EXR_MAGIC:
        raise FormatError(f"{path}: not an OpenEXR file (bad magic number)")
    try:
        with _quiet_stderr():
            f = OpenEXR.File(str(path))
            part = f.parts[0]
            chans = part.channels
            if "RGB" in chans:
                a = np.asarray(chans["RGB"].pixels)
            elif "RGBA" in chans:
                a = np.asarray(chans["RGBA"].pixels)[..., :3]
            elif all(c in chans for c in "RGB"):
                a = np.stack([np.asarray(chans[c].pixels) for c in "RGB"], axis=-1)
            elif "Y" in chans:
                a = np.asarray(chans["Y"].pixels)
            else:
                raise FormatError(f"{path}: no R, G, B or Y channels (found {', '.join(chans)})")
    except FormatError:
        raise
    except Exception as exc:  # OpenEXR raises RuntimeError for truncated or corrupt files
        raise FormatError(f"{path}: corrupt or truncated OpenEXR file ({exc})") from None
    return _check_rgb(a.astype(np.float32), path)


def _read_hdr(path: Path) -> np.ndarray:
    import imagecodecs

    data = path.read_bytes()
    if not (data.startswith(b"#?RADIANCE") or data.startswith(b"#?RGBE")):
        raise FormatError(f"{path}: not a Radiance .hdr file (missing '#?RADIANCE' header)")
    try:
        a = imagecodecs.rgbe_decode(data)
    except Exception as exc:
        raise FormatError(f"{path}: corrupt or truncated Radiance file ({exc})") from None
    return _check_rgb(np.asarray(a, dtype=np.float32), path)


def _read_ldr(path: Path) -> np.ndarray:
    import imagecodecs

    data = path.read_bytes()
    try:
        if path.suffix.lower() == ".png":
            a = imagecodecs.png_decode(data)
        else:
            a = imagecodecs.jpeg8_decode(data)
    except Exception as exc:
        raise FormatError(f"{path}: corrupt or truncated {path.suffix.lstrip('.').upper()} file ({exc})") from None
    a = np.asarray(a)
    scale = 65535.0 if a.dtype == np.uint16 else 255.0
    return _check_rgb(srgb_to_linear(a.astype(np.float32) / scale), path)


_KTX2_MAGIC = b"\xabKTX 20\xbb"


def decode_texels(data: bytes, where: str) -> tuple[np.ndarray, bool]:
    """A texture image's bytes as stored: ``(H, W, C)`` uint8 or uint16 for PNG and JPEG (sRGB-encoded: the
    second value is True), float32 for OpenEXR (linear: False). The kind is told by the bytes, not the name.

    Raises
    ------
    InputError
        An unsupported kind (KTX2, WebP, ...), or a truncated or corrupt image.
    """
    import imagecodecs

    kind = ("PNG" if data[:8] == b"\x89PNG\r\n\x1a\n" else "JPEG" if data[:3] == b"\xff\xd8\xff"
            else "EXR" if data[:4] == _EXR_MAGIC else None)
    if kind is None:
        named = ("KTX2" if data[:8] == _KTX2_MAGIC else "WebP" if data[:4] == b"RIFF" and data[8:12] == b"WEBP"
                 else "unknown")
        raise FormatError(f"{where}: unsupported texture image ({named}; allowed: PNG, JPEG, OpenEXR)")
    try:
        if kind == "EXR":
            with tempfile.NamedTemporaryFile(suffix=".exr") as fh:
                fh.write(data)
                fh.flush()
                return _read_exr(Path(fh.name)), False
        a = imagecodecs.png_decode(data) if kind == "PNG" else imagecodecs.jpeg8_decode(data)
    except FormatError as exc:
        raise FormatError(f"{where}: {str(exc).split(': ', 1)[-1]}") from None
    except Exception as exc:  # noqa: BLE001 - the codecs raise their own types
        raise FormatError(f"{where}: corrupt or truncated {kind} texture ({' '.join(str(exc).split())})") from None
    a = np.asarray(a)
    if a.ndim == 2:
        a = a[..., None]
    if a.dtype not in (np.uint8, np.uint16):
        raise FormatError(f"{where}: {kind} texture of {a.dtype} samples (8 or 16 bits expected)")
    return a, True


def read_texels(path: str | os.PathLike) -> tuple[np.ndarray, bool]:
    """:func:`decode_texels` of a file (missing: an InputError)."""
    p = require_file(path, "texture image")
    return decode_texels(p.read_bytes(), str(p))


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as linear RGB ``float32`` of shape ``(H, W, 3)``.

    ``.exr`` and ``.hdr`` hold linear radiance; ``.png`` and ``.jpg`` are sRGB-decoded to linear.

    Raises
    ------
    InputError
        The file is missing, unreadable, of an unknown type, truncated or corrupt.
    """
    p = require_file(path, "image file")
    suffix = p.suffix.lower()
    if suffix == ".exr":
        return _read_exr(p)
    if suffix in (".hdr", ".pic"):
        return _read_hdr(p)
    if suffix in LDR_SUFFIXES:
        return _read_ldr(p)
    raise FormatError(f"{p}: unknown image type {p.suffix!r} (allowed: .exr, .hdr, .png, .jpg)")


def write_image(path: str | os.PathLike, img: np.ndarray, exposure: float = 0.0, curve: str = "clamp") -> Path:
    """Write linear RGB ``(H, W, 3)`` to ``path`` atomically; the format comes from the suffix.

    ``.exr`` stores float32 linear radiance (ZIP compressed), ``.hdr`` RLE RGBE, ``.png``/``.jpg`` the
    tonemapped 8-bit sRGB image (``exposure`` in stops, ``curve`` as in :func:`tonemap`).
    """
    import imagecodecs

    p = Path(path)
    img = np.ascontiguousarray(np.asarray(img, dtype=np.float32))
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    suffix = p.suffix.lower()
    with atomic_path(p) as tmp:
        if suffix == ".exr":
            import OpenEXR

            header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
            OpenEXR.File(header, {"RGB": img}).write(str(tmp))
        elif suffix in (".hdr", ".pic"):
            tmp.write_bytes(imagecodecs.rgbe_encode(np.maximum(img, 0.0), header=True, rle=True))
        elif suffix == ".png":
            tmp.write_bytes(imagecodecs.png_encode(tonemap(img, exposure, curve)))
        elif suffix in (".jpg", ".jpeg"):
            tmp.write_bytes(imagecodecs.jpeg8_encode(tonemap(img, exposure, curve), level=92))
        else:
            raise SpecError(f"{p}: unknown image type {p.suffix!r} (allowed: .exr, .hdr, .png, .jpg)")
    return p


class Image(np.ndarray):
    """A rendered frame: linear RGB ``(H, W, 3)`` float32 that a notebook shows inline and :meth:`save` writes.

    It is the numpy array that :func:`allfreq.render_prt` and :func:`allfreq.reference` returned before, with
    three additions: ``_repr_png_`` (Jupyter's inline display, tone-mapped by :func:`tonemap` with the image's
    ``exposure`` in stops and its ``curve``), :meth:`save` (EXR, HDR, PNG or JPEG by the suffix, atomically), and
    :attr:`array`, the plain ``ndarray`` (a view). Arithmetic and slicing keep the class and its exposure; a
    result that is not an ``(H, W, 3)`` image displays as an array.

    Examples
    --------
    >>> import numpy as np
    >>> img = Image(np.full((2, 3, 3), 0.18, np.float32), exposure=1.0)
    >>> img.shape, img.exposure, type(img.array).__name__
    ((2, 3, 3), 1.0, 'ndarray')
    >>> img._repr_png_()[:8] == b"\\x89PNG\\r\\n\\x1a\\n"
    True
    """

    exposure: float
    curve: str

    def __new__(cls, data, exposure: float = 0.0, curve: str = "clamp") -> Image:
        obj = np.asarray(data).view(cls)
        obj.exposure, obj.curve = float(exposure), str(curve)
        return obj

    def __array_finalize__(self, obj) -> None:
        self.exposure = float(getattr(obj, "exposure", 0.0))
        self.curve = str(getattr(obj, "curve", "clamp"))

    def __array_wrap__(self, out, context=None, return_scalar=False):
        """A ufunc's or reduction's result stays an Image only while it is an ``(H, W, 3)`` image: a mean is a
        number, a channel a plain array."""
        out = super().__array_wrap__(out, context, return_scalar)
        if isinstance(out, Image) and not (out.ndim == 3 and out.shape[2] == 3):
            out = out.view(np.ndarray)
            return out[()] if out.ndim == 0 else out
        return out

    def __reduce__(self):  # pickles as a plain array plus the display settings
        return (Image, (self.array.copy(), self.exposure, self.curve))

    @property
    def array(self) -> np.ndarray:
        """The pixels as a plain ``ndarray`` (a view: no copy)."""
        return self.view(np.ndarray)

    @property
    def is_rgb(self) -> bool:
        return self.ndim == 3 and self.shape[2] == 3 and self.size > 0

    def tonemapped(self, exposure: float | None = None, curve: str | None = None) -> np.ndarray:
        """``(H, W, 3)`` uint8 sRGB (:func:`tonemap`) at the image's exposure and curve unless given."""
        return tonemap(self.array, self.exposure if exposure is None else exposure, curve or self.curve)

    def _repr_png_(self) -> bytes | None:
        if not self.is_rgb:
            return None
        import imagecodecs

        return bytes(imagecodecs.png_encode(self.tonemapped()))

    def save(self, path: str | os.PathLike, exposure: float | None = None, curve: str | None = None) -> Path:
        """Write the image (:func:`write_image`: ``.exr`` and ``.hdr`` linear, ``.png`` and ``.jpg`` tone-mapped at
        the image's exposure and curve unless given); returns the path."""
        return write_image(path, self.array, self.exposure if exposure is None else exposure, curve or self.curve)


def write_png_u8(path: str | os.PathLike, rgb8: np.ndarray) -> Path:
    """Write an already tonemapped ``(H, W, 3|4)`` uint8 image as PNG, atomically."""
    import imagecodecs

    p = Path(path)
    with atomic_path(p) as tmp:
        tmp.write_bytes(imagecodecs.png_encode(np.ascontiguousarray(rgb8)))
    return p


def check_radiance(img: np.ndarray, name: str, clamp: bool = False) -> tuple[np.ndarray, int]:
    """Check that radiance is finite and non-negative.

    Returns the (possibly clamped) image and the number of pixels that were replaced. Without ``clamp``,
    any invalid pixel raises :class:`InputError` naming how many and the first one.
    """
    bad = ~np.isfinite(img) | (img < 0)
    nbad_pix = int(np.count_nonzero(bad.any(axis=-1))) if img.ndim == 3 else int(np.count_nonzero(bad))
    if nbad_pix == 0:
        return img, 0
    if not clamp:
        pix = np.argwhere(bad.any(axis=-1) if img.ndim == 3 else bad)[0]
        kinds = []
        if np.isnan(img).any():
            kinds.append("NaN")
        if np.isinf(img).any():
            kinds.append("Inf")
        if (img < 0).any():
            kinds.append("negative")
        where = ", ".join(str(int(x)) for x in pix)
        raise InputError(
            f"{name}: {nbad_pix} pixel(s) with {'/'.join(kinds)} radiance (first at {where}); "
            "pass --clamp to replace them with 0"
        )
    out = np.where(bad, 0.0, img).astype(np.float32)
    return out, nbad_pix
