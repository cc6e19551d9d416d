"""The compressors feltcli writes, with configs that every replay-buffer loader can construct.

Zarr format 2 stores a compressor as its config (``.zarray``'s ``compressor``: ``{"id": ..., **params}``)
and a reader rebuilds it with ``numcodecs.get_codec(config)``, that is ``cls(**params)`` of whatever
class the reader registered under the id. UMI, Diffusion Policy and Touch-in-the-Wild register their
own JPEG-XL class under ``imagecodecs_jpegxl`` (``diffusion_policy/codecs/imagecodecs_numcodecs.py``,
imagecodecs declares no numcodecs entry points), whose constructor accepts only
:data:`PORTABLE_JPEGXL_PARAMETERS`. The config that imagecodecs' own ``Jpegxl.get_config()`` writes
also carries ``bitspersample`` and ``squeeze``, and their loaders fail on every image array with
``TypeError: JpegXl.__init__() got an unexpected keyword argument 'bitspersample'``.

:class:`JpegXl` is imagecodecs' codec (same encoder, decoder and bytes) whose config has only those
parameters. It is registered under the same id when this module is imported, so arrays of either
config open here: stores written by feltcli 0.1.0 carry the two extra keys, which imagecodecs'
constructor (and so this one) accepts. ``felt inspect --fix`` rewrites such configs
(:func:`portable_config`).
"""

from __future__ import annotations

from typing import Any

import numcodecs
from imagecodecs.numcodecs import Jpegxl as _ImagecodecsJpegxl
from imagecodecs.numcodecs import register_codecs as _register_imagecodecs

from feltcli.base.errors import StoreError

JPEGXL_CODEC_ID = "imagecodecs_jpegxl"
PORTABLE_JPEGXL_PARAMETERS: tuple[str, ...] = (
    "level",
    "effort",
    "distance",
    "lossless",
    "decodingspeed",
    "photometric",
    "planar",
    "usecontainer",
    "index",
    "keeporientation",
    "numthreads",
)
"""Constructor parameters of the JPEG-XL class that UMI / Diffusion Policy / Touch-in-the-Wild register."""

IMAGE_CODECS: tuple[str, ...] = ("jpegxl", "jpegxl-lossy", "blosc-zstd")
LOW_DIM_CODEC = "blosc-lz4"
"""Low-dim keys (poses, tactile images, times): Blosc LZ4 level 5 with byte shuffle, UMI's default.
It compresses a tactile chunk several times faster than Blosc Zstd level 3, to a larger chunk; a
store's low-dim keys are a few percent of its bytes, and every episode commit rewrites each low-dim
key's last chunk."""


class JpegXl(_ImagecodecsJpegxl):
    """imagecodecs' JPEG-XL codec with a config any loader's ``imagecodecs_jpegxl`` class can construct."""

    codec_id = JPEGXL_CODEC_ID

    def get_config(self) -> dict[str, Any]:
        config = super().get_config()
        return portable_config(config)


def portable_config(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` with only the parameters other loaders' JPEG-XL class accepts (other ids unchanged).

    The dropped ``bitspersample`` and ``squeeze`` only steer encoding (imagecodecs' defaults are the
    values feltcli writes with), so decoding is unchanged.
    """
    if config.get("id") != JPEGXL_CODEC_ID:
        return dict(config)
    return {"id": JPEGXL_CODEC_ID, **{k: config[k] for k in PORTABLE_JPEGXL_PARAMETERS if k in config}}


def is_portable(config: dict[str, Any] | None) -> bool:
    """Whether a stored compressor config opens with the loaders' own codec classes."""
    if config is None or config.get("id") != JPEGXL_CODEC_ID:
        return True
    return set(config) <= {"id", *PORTABLE_JPEGXL_PARAMETERS}


def register() -> None:
    """Register imagecodecs' codecs with numcodecs, with :class:`JpegXl` under ``imagecodecs_jpegxl``."""
    _register_imagecodecs(verbose=False)
    numcodecs.register_codec(JpegXl)


def make_compressor(name: str) -> numcodecs.abc.Codec:
    """The codec for a compressor name.

    ``jpegxl`` (the image default) is lossless JPEG-XL at effort 1: fast to encode and decode at
    ~2.8× compression of a 224×224 RGB frame, where UMI's lossy level-99 setting encodes far slower
    and would dominate ``felt sync``. ``jpegxl-lossy`` (level 90, effort 1: slower to encode, ~27×,
    mean abs error ~1.8/255) is for storage-bound users. ``blosc-zstd`` is lossless and generic;
    low-dim keys use :data:`LOW_DIM_CODEC`.
    ``lossless=`` is always passed explicitly: its default changed between imagecodecs releases.
    """
    if name == "jpegxl":
        return JpegXl(lossless=True, effort=1)
    if name == "jpegxl-lossy":
        return JpegXl(lossless=False, level=90, effort=1)
    if name == "blosc-zstd":
        return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)
    if name == LOW_DIM_CODEC:
        return numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE)
    raise StoreError(f"unknown compressor {name!r}", hint=f"choose one of {', '.join(IMAGE_CODECS)}")


register()
