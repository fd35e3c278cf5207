"""Make the image codecs of the authors' release (imagecodecs' JPEG-XL and friends) known to zarr."""

from __future__ import annotations

_registered = False


def register_codecs() -> None:
    """Register imagecodecs' numcodecs codecs (id `imagecodecs_jpegxl`, ...) once per process."""
    global _registered
    if _registered:
        return
    try:
        from imagecodecs.numcodecs import register_codecs as _register
    except ImportError:  # imagecodecs missing: Blosc stores still open; JPEG-XL ones will say so
        return
    _register(verbose=False)
    _registered = True
