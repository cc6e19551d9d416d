"""The online prediction API: RGB frames in, generated tactile images or latent features out.

Paper §"Deploying the Tactile Generator" (online deployment and latent-feature deployment): the
trained generator :math:`G_\\phi` replaces the physical tactile reading with
:math:`\\widetilde{I^{tac}_t} = G_\\phi(I^{vis}_t)` from the live RGB stream, or provides the per-pad
feature maps :math:`z_t = (z^L_t, z^R_t)`, each 12×32×C (C = 256 for the paper preset), taken after the
convolutional readout and before the heads (supplement §"Convolutional Readout and Latent Features").

>>> gen = TactileGenerator.from_checkpoint("runs/latest/best.pt", device="cuda")  # doctest: +SKIP
>>> gen.predict(rgb_uint8_hxwx3).shape                                           # doctest: +SKIP
(12, 64)

Preprocessing is the one sync and train use: a frame that is not already the synced size is centre
cropped to a square and resized with area interpolation (:func:`feltcli.frames.cleanup.center_crop_resize`,
the function ``felt sync`` uses), then converted and ImageNet-normalised by the encoder's
:func:`feltcli.model.encoder.preprocess_images` (which also resizes to the encoder input size, as train does).

The GPU paths (bf16/fp16 autocast, ``torch.compile``, CUDA-graph replay of the forward) are written and
guarded but have not been run on a GPU in this project; see docs/augment.md.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from feltcli.base.defaults import OUTPUT_SIZE
from feltcli.base.errors import ConfigError, InputError
from feltcli.base.settings import reject_unknown

Precision = Literal["fp32", "bf16", "fp16"]
PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "fp16")
"""The generator's autocast settings, for inference and for training: fp32 (no autocast), bf16 (the
paper trains with bf16 AMP) or fp16 (GPUs only; training scales its loss, see :mod:`feltcli.train.loop`)."""
_AUTOCAST_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}

SYNCED_FRAME_SIZE = OUTPUT_SIZE
"""Side of the square frames sync stores (:data:`feltcli.base.defaults.OUTPUT_SIZE`, 224)."""

OUTPUT_KINDS: tuple[str, ...] = ("pressure", "contact_logits", "intensity", "latent", "latent_mean")
DEVICE_TYPES: tuple[str, ...] = ("cpu", "cuda", "mps")


def resolve_device(device: str | torch.device) -> torch.device:
    """A torch device from a user string: ``auto`` (CUDA when torch sees a GPU, else the CPU), ``cpu``,
    ``cuda``, ``cuda:N`` or ``mps``; a CUDA device that is not there is a :class:`ConfigError`."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ConfigError(f"unknown device {device!r}", hint="use auto, cpu, cuda or cuda:N") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(
                f"device {device!r} requested but CUDA is not available to this torch ({torch.__version__})",
                hint="use --device cpu, or install a CUDA build of torch",
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type not in DEVICE_TYPES:
        raise ConfigError(f"unsupported device {device!r}", hint="use auto, cpu or cuda")
    return dev


def check_precision(precision: str) -> Precision:
    if precision not in PRECISIONS:
        raise ConfigError(f"unknown precision {precision!r}", hint=f"choose one of {', '.join(PRECISIONS)}")
    return precision  # type: ignore[return-value]


def autocast_dtype(precision: str) -> torch.dtype | None:
    """The autocast dtype of a precision setting; None for fp32 (no autocast)."""
    return _AUTOCAST_DTYPES.get(check_precision(precision))


def autocast_context(
    device: torch.device, precision: str, *, cache_enabled: bool | None = None
) -> AbstractContextManager[Any]:
    """The autocast a ``precision`` setting means on ``device``: bf16 or fp16 autocast, none for fp32.

    ``cache_enabled=False`` for a forward captured in a CUDA graph (cached casts would be baked in);
    None keeps torch's default.
    """
    dtype = autocast_dtype(precision)
    if dtype is None:
        return nullcontext()
    return torch.autocast(device.type, dtype=dtype, cache_enabled=cache_enabled)


def check_device_precision(device: torch.device, precision: str) -> None:
    """fp16 autocast is for GPUs: the CPU's fp16 kernels are slow and partial."""
    if check_precision(precision) == "fp16" and device.type == "cpu":
        raise ConfigError("fp16 autocast is for GPUs", hint="use --precision bf16 or fp32 on the CPU")


def as_frame_batch(
    rgb: Any, *, source: str | os.PathLike[str] | None = None
) -> tuple[np.ndarray | torch.Tensor, bool]:
    """Validate RGB input: uint8 (H,W,3) or (B,H,W,3), numpy or torch. Returns ``(batch, was_single)``."""
    if not isinstance(rgb, np.ndarray | torch.Tensor):
        rgb = np.asarray(rgb)
    dtype_ok = rgb.dtype == torch.uint8 if isinstance(rgb, torch.Tensor) else rgb.dtype == np.uint8
    shape = tuple(rgb.shape)
    if not dtype_ok or len(shape) not in (3, 4) or shape[-1] != 3:
        raise InputError(
            f"expected uint8 RGB frames of shape (H, W, 3) or (B, H, W, 3), got {rgb.dtype} {shape}",
            path=source,
        )
    if min(shape[-3:-1]) < 1 or (len(shape) == 4 and shape[0] == 0):
        raise InputError(f"empty RGB input of shape {shape}", path=source)
    return (rgb[None] if len(shape) == 3 else rgb), len(shape) == 3


def to_synced_frames(frames: np.ndarray | torch.Tensor, frame_size: int) -> np.ndarray | torch.Tensor:
    """Centre crop each frame to a square and area-resize it to ``frame_size``, as ``felt sync`` does.

    The crop is sync's own geometry (:meth:`feltcli.frames.cleanup.CropBox.centered`, even offsets); sync
    resizes with swscale's area filter on the decoded video frame, here OpenCV's ``INTER_AREA`` on
    the RGB frame does the same averaging. Frames already at the synced size pass through untouched.
    """
    height, width = int(frames.shape[1]), int(frames.shape[2])
    if height == width == frame_size:
        return frames
    import cv2

    from feltcli.frames.cleanup import CropBox

    crop = CropBox.centered(width, height)
    array = frames.cpu().numpy() if isinstance(frames, torch.Tensor) else frames
    square = array[:, crop.y0 : crop.y0 + crop.side, crop.x0 : crop.x0 + crop.side]
    if crop.side == frame_size:
        return np.ascontiguousarray(square)
    return np.stack([cv2.resize(f, (frame_size, frame_size), interpolation=cv2.INTER_AREA) for f in square])


class _CudaGraphForward:
    """Replays a captured CUDA graph of ``fn`` for each input shape seen (static shapes, batch-1 latency).

    Follows the capture recipe of ``torch.cuda.graphs`` docs: warm up on a side stream, capture into
    static buffers, copy inputs in and clone outputs out on replay. Autocast caching is disabled
    inside ``fn`` (required for capture). Untested on GPU in this project.
    """

    def __init__(self, fn: Callable[[torch.Tensor], dict[str, torch.Tensor]], warmup_iters: int = 3):
        self._fn = fn
        self._warmup_iters = warmup_iters
        self._graphs: dict[
            tuple[int, ...], tuple[torch.cuda.CUDAGraph, torch.Tensor, dict[str, torch.Tensor]]
        ] = {}

    def __call__(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        key = tuple(images.shape)
        if key not in self._graphs:
            self._graphs[key] = self._capture(images)
        graph, static_in, static_out = self._graphs[key]
        static_in.copy_(images)
        graph.replay()
        return {name: value.clone() for name, value in static_out.items()}

    def _capture(
        self, images: torch.Tensor
    ) -> tuple[torch.cuda.CUDAGraph, torch.Tensor, dict[str, torch.Tensor]]:
        static_in = images.clone()
        side = torch.cuda.Stream(device=images.device)
        side.wait_stream(torch.cuda.current_stream(images.device))
        with torch.cuda.stream(side):
            for _ in range(self._warmup_iters):
                self._fn(static_in)
        torch.cuda.current_stream(images.device).wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        # a private memory pool per graph: graphs of different shapes replay in any order
        with torch.cuda.graph(graph):
            static_out = self._fn(static_in)
        return graph, static_in, static_out


class TactileGenerator:
    """A trained FELT generator ready for batch or per-frame prediction.

    Wraps any module that follows the ``feltcli.model.generator.FeltModel`` contract: ``input_size``
    and ``forward(images) -> GeneratorOutput`` with ``pressure`` (B,12,64) and ``latent``
    (B,2,12,32,C) (``None`` for the ablations without a convolutional readout).

    ``precision`` bf16/fp16 runs the model under autocast (the paper trains with bf16 AMP);
    ``compile`` wraps the forward in ``torch.compile`` (``compile_options`` go to it, e.g.
    ``{"mode": "max-autotune"}``); ``cuda_graphs`` replays the forward as a captured CUDA graph per
    input shape (with ``compile``, inductor's ``reduce-overhead`` mode does the capturing).
    ``validity_mask`` ((frame_size, frame_size) bool, False = invalid fisheye border) is applied to
    every frame before normalisation, as train does.
    """

    def __init__(
        self,
        model: nn.Module,
        *,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        compile: bool = False,
        compile_options: dict[str, Any] | None = None,
        cuda_graphs: bool = False,
        frame_size: int = SYNCED_FRAME_SIZE,
        validity_mask: np.ndarray | None = None,
        checkpoint_path: str | os.PathLike[str] | None = None,
        model_config: dict[str, Any] | None = None,
    ):
        self.device = resolve_device(device)
        self.precision: Precision = check_precision(precision)
        if cuda_graphs and self.device.type != "cuda":
            raise ConfigError(
                "CUDA graphs need a CUDA device", hint="drop --cuda-graphs or use --device cuda"
            )
        check_device_precision(self.device, self.precision)
        self.model = model.to(self.device).eval()
        for parameter in self.model.parameters():
            parameter.requires_grad_(False)
        self.input_size = int(model.input_size)
        self.frame_size = int(frame_size)
        if validity_mask is not None and tuple(np.shape(validity_mask)) != (self.frame_size, self.frame_size):
            raise ConfigError(
                f"validity mask is {np.shape(validity_mask)}, frames are {self.frame_size}×{self.frame_size}"
            )
        self.validity_mask = None if validity_mask is None else np.asarray(validity_mask, dtype=bool)
        self._mask_on_device = (
            None if self.validity_mask is None else torch.from_numpy(self.validity_mask).to(self.device)
        )
        self.checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
        self.model_config = dict(model_config or {})
        self.compiled = bool(compile)
        self.cuda_graphs = bool(cuda_graphs)
        self._forward: Callable[[torch.Tensor], dict[str, torch.Tensor]] = self._eager_forward
        if compile:
            options = {"dynamic": False, **(compile_options or {})}
            if cuda_graphs:
                options.setdefault("mode", "reduce-overhead")
            self._forward = torch.compile(self._eager_forward, **options)
        elif cuda_graphs:
            self._forward = _CudaGraphForward(self._eager_forward)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike[str],
        *,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        compile: bool = False,
        compile_options: dict[str, Any] | None = None,
        cuda_graphs: bool = False,
        validity_mask: np.ndarray | None = None,
        use_ema: bool = True,
    ) -> TactileGenerator:
        """Load a ``felt train`` checkpoint (the EMA weights by default, as the paper evaluates).

        The frame size and validity mask the checkpoint was trained with are taken from its config
        unless given here.
        """
        from feltcli.model.checkpoint import load_model

        dev = resolve_device(device)
        model, config = load_model(Path(path), device=str(dev), use_ema=use_ema)
        frame_size = _frame_size_from_config(config)
        if validity_mask is None:
            validity_mask = _validity_mask_from_config(config, frame_size, path)
        return cls(
            model,
            device=dev,
            precision=precision,
            compile=compile,
            compile_options=compile_options,
            cuda_graphs=cuda_graphs,
            frame_size=frame_size,
            validity_mask=validity_mask,
            checkpoint_path=path,
            model_config=config,
        )

    # ------------------------------------------------------------------ model call
    def _autocast(self) -> AbstractContextManager[Any]:
        # cache_enabled=False: cached casts would be baked into a captured CUDA graph.
        return autocast_context(self.device, self.precision, cache_enabled=False)

    def _eager_forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        with self._autocast():
            out = self.model(images)
        result = {"pressure": out.pressure, "contact_logits": out.contact_logits, "intensity": out.intensity}
        if out.latent is not None:
            result["latent"] = out.latent
        return result

    def prepare(self, rgb: Any, *, synced: bool = False) -> tuple[torch.Tensor, bool]:
        """uint8 (H,W,3) or (B,H,W,3) RGB → encoder input (B,3,S,S) on the device; and was it 1 frame.

        Camera frames are centre-cropped and area-resized to the synced size first (sync's step);
        ``synced=True`` says the frames come from a synced store and go to the encoder's
        preprocessing as they are, exactly as train reads them.
        """
        from feltcli.model.encoder import preprocess_images

        frames, single = as_frame_batch(rgb)
        if not synced:
            frames = to_synced_frames(frames, self.frame_size)
        tensor = torch.as_tensor(frames)
        if self.device.type == "cuda":
            # upload uint8 (4× less than float) and normalise on the GPU
            tensor = tensor.pin_memory().to(self.device, non_blocking=True)
        mask = self._mask_on_device
        if mask is not None and tuple(tensor.shape[1:3]) != tuple(mask.shape):
            raise InputError(
                f"frames are {tuple(tensor.shape[1:3])} but the validity mask is {tuple(mask.shape)}",
                hint="the checkpoint was trained on frames of the mask's size",
            )
        return preprocess_images(tensor, self.input_size, validity_mask=mask, device=self.device), single

    @torch.inference_mode()
    def run(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """The model on preprocessed images: ``pressure``, ``contact_logits``, ``intensity``, ``latent``."""
        return self._forward(images)

    @torch.inference_mode()
    def infer(
        self, rgb: Any, outputs: Sequence[str] = ("pressure",), *, synced: bool = False
    ) -> dict[str, np.ndarray]:
        """Selected outputs for uint8 RGB frames, as float32 numpy arrays with a batch axis.

        ``latent_mean`` is the spatial mean of each pad's latent map, left then right: the 2C-d
        (512-d for the paper preset) vector the paper's latent-feature policy consumes
        (supplement §"Policy Configurations", (4)).
        """
        reject_unknown(dict.fromkeys(outputs), OUTPUT_KINDS, what="outputs")
        images, _ = self.prepare(rgb, synced=synced)
        result = self.run(images)
        arrays: dict[str, np.ndarray] = {}
        for name in outputs:
            if name in ("latent", "latent_mean"):
                if "latent" not in result:
                    raise ConfigError(
                        "this checkpoint's generator has no latent feature maps (an ablation without the "
                        "convolutional readout)",
                        path=self.checkpoint_path,
                        hint="use --mode tactile, or a checkpoint of the full model",
                    )
                latent = result["latent"].float()
                value = latent.mean(dim=(2, 3)).flatten(1) if name == "latent_mean" else latent
            else:
                value = result[name].float()
            arrays[name] = value.cpu().numpy()
        return arrays

    def predict(self, rgb: Any) -> np.ndarray:
        """Generated tactile image(s): (12, 64) for one frame, (B, 12, 64) for a batch; float32."""
        _, single = as_frame_batch(rgb)
        pressure = self.infer(rgb, ("pressure",))["pressure"]
        return pressure[0] if single else pressure

    def features(self, rgb: Any, *, pool: Literal["none", "mean"] = "none") -> np.ndarray:
        """Latent tactile features: (…, 2, 12, 32, C) per-pad maps, or (…, 2C) with ``pool="mean"``."""
        if pool not in ("none", "mean"):
            raise ConfigError(f"unknown latent pool {pool!r}", hint="use none or mean")
        _, single = as_frame_batch(rgb)
        name = "latent_mean" if pool == "mean" else "latent"
        latent = self.infer(rgb, (name,))[name]
        return latent[0] if single else latent

    def output_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-frame shape of each output (one probe call on a black frame)."""
        probe = np.zeros((1, self.frame_size, self.frame_size, 3), dtype=np.uint8)
        images, _ = self.prepare(probe)
        result = self.run(images)
        shapes = {name: tuple(value.shape[1:]) for name, value in result.items()}
        if "latent" in shapes:
            shapes["latent_mean"] = (2 * shapes["latent"][-1],)
        return shapes


def _frame_size_from_config(config: dict[str, Any]) -> int:
    """The synced frame size the checkpoint was trained on (train config ``data.frame_size``); else 224."""
    data = config.get("data")
    value = data.get("frame_size") if isinstance(data, dict) else None
    return int(value) if isinstance(value, int) and value > 0 else SYNCED_FRAME_SIZE


def _validity_mask_from_config(config: dict[str, Any], frame_size: int, path: Any) -> np.ndarray | None:
    """The fisheye validity mask train applied, when the checkpoint's config names one (a PNG)."""
    train = config.get("train")
    mask_path = train.get("validity_mask") if isinstance(train, dict) else None  # TrainConfig.validity_mask
    if not mask_path:
        return None
    from feltcli.frames.cleanup import load_validity_mask

    if not Path(mask_path).is_file():
        raise InputError(
            f"the checkpoint was trained with the validity mask {mask_path}, which is not there",
            path=path,
            hint="pass the mask (validity_mask=...) or restore the file",
        )
    return load_validity_mask(mask_path, (frame_size, frame_size))
