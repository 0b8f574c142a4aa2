"""Image encoders φ for the reward model, each with its own explicit preprocessing.

Pretrained robot-vision encoders expect a precise input: VIP and R3M a torchvision ResNet fed
[0, 1] pixels resized to 256, center-cropped to 224 and ImageNet-normalised; LIV CLIP's RN50
tower fed CLIP-normalised 224×224 images. A wrong scale or layout does not crash, it silently
gives poor rewards, so every encoder carries a :class:`Preprocess` that takes raw uint8
(B, H, W, 3) camera frames and refuses anything else instead of guessing from pixel values.

The ResNets use torchvision's parameter names and CLIP's tower uses CLIP's, so
:mod:`gcr.reward.checkpoints` loads the public VIP / R3M / LIV files by stripping a prefix.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gcr.errors import GcrError

__all__ = [
    "CLIP",
    "CLIPResNet50",
    "ENCODERS",
    "Encoder",
    "IMAGENET",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "CLIP_MEAN",
    "CLIP_STD",
    "Preprocess",
    "ResNet",
    "SMALL",
    "encoder_from_spec",
    "SmallConv",
    "bf16_autocast",
    "build_encoder",
    "channels_last",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

_LAYOUT = "uint8 frames of shape (B, H, W, 3) (batch, height, width, RGB)"


# --- preprocessing ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Preprocess:
    """uint8 (B, H, W, 3) frames → float32 (B, 3, h, w): /input_scale, resize, crop, normalise.

    ``resize`` sets the shorter side (aspect kept, as torchvision's ``Resize(int)``); ``crop`` is
    a center crop. Both are skipped when None.
    """

    input_scale: float = 255.0
    resize: int | None = None
    crop: int | None = None
    mean: tuple[float, float, float] = (0.5, 0.5, 0.5)
    std: tuple[float, float, float] = (0.5, 0.5, 0.5)

    def __post_init__(self):
        if not self.input_scale > 0:
            raise GcrError(f"Preprocess.input_scale must be > 0 (255.0 maps uint8 to [0, 1]), got {self.input_scale}")
        for field in ("resize", "crop"):
            v = getattr(self, field)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise GcrError(f"Preprocess.{field} must be a positive int or None, got {v!r}")
        if len(self.mean) != 3 or len(self.std) != 3 or min(self.std) <= 0:
            raise GcrError(
                f"Preprocess mean/std must be three numbers (RGB), std > 0; got mean={self.mean}, std={self.std}"
            )
        # Tuples, so the dataclass stays hashable and JSON-friendly whatever the caller passed.
        object.__setattr__(self, "mean", tuple(float(m) for m in self.mean))
        object.__setattr__(self, "std", tuple(float(s) for s in self.std))

    def __call__(self, frames, device: torch.device | str | None = None) -> torch.Tensor:
        x = _uint8_batch(frames)
        if device is not None:
            x = x.to(device)  # move as uint8: a quarter of the bytes of float32
        x = x.permute(0, 3, 1, 2).float()
        if self.resize is not None:
            x = _resize_shorter(x, self.resize)
        if self.crop is not None:
            x = _center_crop(x, self.crop)
        # (x / scale − mean) / std as one affine; resize and crop commute with it.
        std = torch.tensor(self.std, device=x.device).view(1, 3, 1, 1)
        mean = torch.tensor(self.mean, device=x.device).view(1, 3, 1, 1)
        return (x * (1.0 / (self.input_scale * std)) - mean / std).contiguous()


#: VIP / R3M: [0, 1] pixels, resize 256, center-crop 224, ImageNet statistics.
IMAGENET = Preprocess(255.0, 256, 224, IMAGENET_MEAN, IMAGENET_STD)
#: LIV / CLIP: [0, 1] pixels, resize 224, center-crop 224, CLIP statistics.
CLIP = Preprocess(255.0, 224, 224, CLIP_MEAN, CLIP_STD)
#: Encoders trained from scratch: frames at their own size, mapped to [−1, 1].
SMALL = Preprocess(255.0, None, None, (0.5, 0.5, 0.5), (0.5, 0.5, 0.5))


def _uint8_batch(frames) -> torch.Tensor:
    """Validate the layout and return a uint8 torch tensor (B, H, W, 3); never infers a layout."""
    if isinstance(frames, np.ndarray):
        arr = frames
    elif isinstance(frames, torch.Tensor):
        arr = frames
    else:
        raise GcrError(
            f"expected {_LAYOUT} as a NumPy array or torch tensor, got {type(frames).__name__}; "
            "stack frames with np.stack(frames)"
        )
    shape, dtype = tuple(arr.shape), arr.dtype
    if dtype not in (np.uint8, torch.uint8):
        raise GcrError(
            f"expected {_LAYOUT}, got dtype {dtype}; pass the camera's raw uint8 frames "
            "(floats in [0, 1] convert with (x * 255).round().astype(np.uint8))"
        )
    if len(shape) == 3 and shape[-1] == 3:
        raise GcrError(f"expected {_LAYOUT}, got one frame of shape {shape}; add a batch axis: frames[None]")
    if len(shape) != 4:
        raise GcrError(f"expected {_LAYOUT}, got shape {shape}")
    if shape[-1] != 3:
        if shape[1] == 3:
            raise GcrError(
                f"expected {_LAYOUT}, got channels-first {shape}; "
                "transpose with frames.transpose(0, 2, 3, 1) (NumPy) or frames.permute(0, 2, 3, 1) (torch)"
            )
        raise GcrError(
            f"expected {_LAYOUT}, got {shape[-1]} channels in shape {shape}; "
            "drop alpha with frames[..., :3], or repeat a grey channel 3 times"
        )
    if isinstance(arr, np.ndarray):
        # Flipped camera images (frames[:, ::-1]) have negative strides, which torch rejects.
        arr = torch.from_numpy(np.ascontiguousarray(arr))
    return arr


def _resize_shorter(x: torch.Tensor, size: int) -> torch.Tensor:
    h, w = x.shape[-2:]
    if min(h, w) == size:
        return x
    # torchvision's rule: the longer side is int(size * long / short), truncated.
    oh, ow = (size, int(size * w / h)) if h <= w else (int(size * h / w), size)
    return F.interpolate(x, size=(oh, ow), mode="bilinear", align_corners=False, antialias=True)


def _center_crop(x: torch.Tensor, size: int) -> torch.Tensor:
    h, w = x.shape[-2:]
    if h < size or w < size:
        raise GcrError(
            f"cannot center-crop {h}×{w} frames to {size}×{size}; "
            "set Preprocess.resize to at least the crop size, or feed larger frames"
        )
    top, left = int(round((h - size) / 2.0)), int(round((w - size) / 2.0))
    return x[..., top : top + size, left : left + size]


# --- the encoder interface -------------------------------------------------------------------


class Encoder(nn.Module):
    """φ: ``forward`` takes preprocessed float (B, 3, h, w); ``embed`` takes raw uint8 frames."""

    def __init__(self, name: str, embed_dim: int, preprocess: Preprocess):
        super().__init__()
        self.name = name
        self.embed_dim = embed_dim
        self.preprocess = preprocess

    def embed(self, frames) -> torch.Tensor:
        """(B, D) embeddings of uint8 (B, H, W, 3) frames; wrap in ``torch.no_grad()`` for inference."""
        device = next(self.parameters()).device
        return self(self.preprocess(frames, device=device))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def spec(self) -> dict:
        """JSON-able architecture (``kind`` + constructor arguments); :func:`encoder_from_spec` rebuilds it.

        A reward checkpoint stores this, so a backbone that came from a VIP/LIV file (whose shapes
        were read from that file) loads again without it.
        """
        raise GcrError(
            f"encoder {type(self).__name__} cannot be saved in a reward checkpoint: it has no spec(); "
            "give it a spec() returning its constructor arguments and a case in encoder_from_spec"
        )


def channels_last(encoder: Encoder) -> Encoder:
    """Conv training on CPU runs 2–4× faster in channels_last with bf16 autocast."""
    return encoder.to(memory_format=torch.channels_last)


def bf16_autocast(enabled: bool = True, device_type: str = "cpu"):
    """For training steps only: bf16 makes small-conv *inference* slower on CPU, keep it fp32."""
    if not enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device_type, dtype=torch.bfloat16)


def _init_convs(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


# --- SmallConv -------------------------------------------------------------------------------


def _conv_out(size: int, stride: int) -> int:
    return (size - 1) // stride + 1  # 3×3, padding 1


class SmallConv(Encoder):
    """Four 3×3 convs (strides 2, 2, 2, 1) → flatten → Linear → LayerNorm: ~3 ms per 84×84 frame on one busy core.

    The flatten keeps *where* things are (the cube, the gripper), which global pooling would
    average away. Frames of another size are pooled to the grid of ``image_size``.
    """

    def __init__(
        self,
        embed_dim: int = 128,
        image_size: int = 84,
        channels: tuple[int, ...] = (32, 32, 64, 64),
        strides: tuple[int, ...] = (2, 2, 2, 1),
        preprocess: Preprocess = SMALL,
    ):
        super().__init__("small_conv", embed_dim, preprocess)
        if len(channels) != len(strides):
            raise GcrError(f"SmallConv needs one stride per conv layer, got channels={channels}, strides={strides}")
        layers, c_in, grid = [], 3, image_size
        for c_out, s in zip(channels, strides):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=s, padding=1), nn.ReLU(inplace=True)]
            c_in, grid = c_out, _conv_out(grid, s)
        self.convs = nn.Sequential(*layers)
        self.grid = grid
        self.head = nn.Linear(c_in * grid * grid, embed_dim)
        self.norm = nn.LayerNorm(embed_dim)
        self._args = {
            "embed_dim": embed_dim,
            "image_size": image_size,
            "channels": list(channels),
            "strides": list(strides),
        }
        _init_convs(self)

    def spec(self) -> dict:
        return {"kind": "small_conv", **self._args}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.convs(x)
        if h.shape[-2:] != (self.grid, self.grid):
            h = F.adaptive_avg_pool2d(h, self.grid)
        return self.norm(self.head(h.flatten(1)))


# --- torchvision-layout ResNet (VIP, R3M) ----------------------------------------------------


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = _tv_downsample(inplanes, planes, stride)

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + identity)


class Bottleneck(nn.Module):
    """torchvision's v1.5 bottleneck: the stride sits on the 3×3 conv."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _tv_downsample(inplanes, planes * 4, stride)

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + identity)


def _tv_downsample(inplanes: int, out: int, stride: int) -> nn.Module | None:
    if stride == 1 and inplanes == out:
        return None
    return nn.Sequential(nn.Conv2d(inplanes, out, 1, stride=stride, bias=False), nn.BatchNorm2d(out))


#: depth → (block, blocks per stage), as torchvision builds them.
RESNET_DEPTHS: dict[int, tuple[type[nn.Module], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
}


class ResNet(Encoder):
    """A ResNet with torchvision's parameter names, so VIP / R3M / torchvision files load as-is.

    ``fc_out`` None makes ``fc`` the identity (R3M: 512-d for depth 18/34, 2048-d for 50);
    an int makes it Linear(features → fc_out) (VIP: ResNet-50 with fc_out 1024).
    """

    def __init__(
        self, depth: int = 18, fc_out: int | None = None, preprocess: Preprocess = IMAGENET, name: str | None = None
    ):
        if depth not in RESNET_DEPTHS:
            raise GcrError(f"ResNet depth must be one of {sorted(RESNET_DEPTHS)}, got {depth}")
        block, blocks = RESNET_DEPTHS[depth]
        features = 512 * block.expansion
        super().__init__(name or f"resnet{depth}", fc_out or features, preprocess)
        self.depth = depth
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        inplanes = 64
        for i, (planes, n) in enumerate(zip((64, 128, 256, 512), blocks)):
            stage = []
            for j in range(n):
                stage.append(block(inplanes, planes, stride=2 if (i > 0 and j == 0) else 1))
                inplanes = planes * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*stage))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(features, fc_out) if fc_out else nn.Identity()
        self.fc_out = fc_out
        _init_convs(self)

    def spec(self) -> dict:
        return {"kind": "resnet", "depth": self.depth, "fc_out": self.fc_out, "name": self.name}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))


# --- CLIP's modified ResNet-50 image tower (LIV) ---------------------------------------------


class CLIPBottleneck(nn.Module):
    """CLIP's bottleneck: every conv has stride 1; a stride > 1 is an AvgPool2d before conv3.

    The shortcut is ``downsample`` = (AvgPool2d named "-1", 1×1 conv "0", BN "1"), so its
    parameters are ``downsample.0.weight`` and ``downsample.1.*``, as in CLIP's files.
    """

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        out = planes * 4
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu1 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu2 = nn.ReLU(inplace=True)
        self.avgpool = nn.AvgPool2d(stride) if stride > 1 else nn.Identity()
        self.conv3 = nn.Conv2d(planes, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.relu3 = nn.ReLU(inplace=True)
        self.downsample = None
        if stride > 1 or inplanes != out:
            self.downsample = nn.Sequential()
            self.downsample.add_module("-1", nn.AvgPool2d(stride) if stride > 1 else nn.Identity())
            self.downsample.add_module("0", nn.Conv2d(inplanes, out, 1, bias=False))
            self.downsample.add_module("1", nn.BatchNorm2d(out))

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu1(self.bn1(self.conv1(x)))
        out = self.relu2(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(self.avgpool(out)))
        return self.relu3(out + identity)


class AttentionPool2d(nn.Module):
    """CLIP's attention pooling: the mean token, with a learned position embedding, attends to all."""

    def __init__(self, spatial: int, embed_dim: int, heads: int, output_dim: int):
        super().__init__()
        if embed_dim % heads:
            raise GcrError(f"attention pool width {embed_dim} is not divisible by {heads} heads")
        self.spatial = spatial
        self.positional_embedding = nn.Parameter(torch.randn(spatial * spatial + 1, embed_dim) / embed_dim**0.5)
        self.k_proj = nn.Linear(embed_dim, embed_dim)
        self.q_proj = nn.Linear(embed_dim, embed_dim)
        self.v_proj = nn.Linear(embed_dim, embed_dim)
        self.c_proj = nn.Linear(embed_dim, output_dim)
        self.num_heads = heads

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        if h * w + 1 != self.positional_embedding.shape[0]:
            raise GcrError(
                f"CLIP's attention pool was built for a {self.spatial}×{self.spatial} feature map "
                f"({self.spatial * 32}×{self.spatial * 32} input), got {h}×{w}; "
                "feed frames through encoder.preprocess (or encoder.embed)"
            )
        x = x.flatten(2).transpose(1, 2)  # (B, HW, C)
        x = torch.cat([x.mean(dim=1, keepdim=True), x], dim=1) + self.positional_embedding.to(x.dtype)
        d = c // self.num_heads
        q = self.q_proj(x[:, :1]).view(b, 1, self.num_heads, d).transpose(1, 2)
        k = self.k_proj(x).view(b, -1, self.num_heads, d).transpose(1, 2)
        v = self.v_proj(x).view(b, -1, self.num_heads, d).transpose(1, 2)
        out = F.scaled_dot_product_attention(q, k, v)  # (B, heads, 1, d)
        return self.c_proj(out.transpose(1, 2).reshape(b, c))


class CLIPResNet50(Encoder):
    """CLIP's RN50 image tower with CLIP's parameter names (LIV stores it as ``model.visual.*``).

    Defaults are the real RN50: width 64, blocks (3, 4, 6, 3), 32 heads, 1024-d output, 224×224
    input. ``width`` / ``layers`` / ``input_resolution`` build small variants for tests.
    """

    def __init__(
        self,
        width: int = 64,
        layers: tuple[int, int, int, int] = (3, 4, 6, 3),
        output_dim: int = 1024,
        heads: int | None = None,
        input_resolution: int = 224,
        preprocess: Preprocess | None = None,
    ):
        spatial = _clip_grid(input_resolution)
        if spatial < 1:
            raise GcrError(f"CLIP RN50 input_resolution {input_resolution} is too small (needs >= 32)")
        if preprocess is None:
            preprocess = Preprocess(255.0, input_resolution, input_resolution, CLIP_MEAN, CLIP_STD)
        super().__init__("clip_rn50", output_dim, preprocess)
        self.input_resolution = input_resolution
        self.conv1 = nn.Conv2d(3, width // 2, 3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(width // 2)
        self.relu1 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(width // 2, width // 2, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width // 2)
        self.relu2 = nn.ReLU(inplace=True)
        self.conv3 = nn.Conv2d(width // 2, width, 3, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(width)
        self.relu3 = nn.ReLU(inplace=True)
        self.avgpool = nn.AvgPool2d(2)
        inplanes = width
        for i, n in enumerate(layers):
            planes = width * 2**i
            stage = []
            for j in range(n):
                stage.append(CLIPBottleneck(inplanes, planes, stride=2 if (i > 0 and j == 0) else 1))
                inplanes = planes * 4
            setattr(self, f"layer{i + 1}", nn.Sequential(*stage))
        embed = width * 32
        self.attnpool = AttentionPool2d(spatial, embed, heads or embed // 64, output_dim)
        self._args = {
            "width": width,
            "layers": list(layers),
            "output_dim": output_dim,
            "heads": heads or embed // 64,
            "input_resolution": input_resolution,
        }
        _init_convs(self)

    def spec(self) -> dict:
        return {"kind": "clip_rn50", **self._args}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu1(self.bn1(self.conv1(x)))
        x = self.relu2(self.bn2(self.conv2(x)))
        x = self.avgpool(self.relu3(self.bn3(self.conv3(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.attnpool(x)


def _clip_grid(size: int) -> int:
    """Feature-map side for a size×size input: stride-2 conv, then four ÷2 average pools."""
    s = _conv_out(size, 2)
    for _ in range(4):
        s //= 2
    return s


# --- registry --------------------------------------------------------------------------------


def _small_conv(embed_dim: int, image_size: int) -> Encoder:
    return SmallConv(embed_dim=embed_dim, image_size=image_size)


def _resnet(depth: int) -> Callable[[int, int], Encoder]:
    def build(embed_dim: int | None, image_size: int) -> Encoder:
        # From scratch at the frames' own size: ImageNet statistics, no resize to 224.
        return ResNet(depth, fc_out=embed_dim, preprocess=Preprocess(255.0, None, None, IMAGENET_MEAN, IMAGENET_STD))

    return build


def _clip_rn50(embed_dim: int, image_size: int) -> Encoder:
    return CLIPResNet50(output_dim=embed_dim, input_resolution=image_size)


#: name → builder(embed_dim, image_size). Shapes of the public checkpoints come from
#: :func:`gcr.reward.checkpoints.load_pretrained`, which reads them from the file.
ENCODERS: dict[str, Callable[[int, int], Encoder]] = {
    "small_conv": _small_conv,
    "resnet18": _resnet(18),
    "resnet34": _resnet(34),
    "resnet50": _resnet(50),
    "clip_rn50": _clip_rn50,
}


def build_encoder(name: str, embed_dim: int | None = 128, image_size: int = 84) -> Encoder:
    """A freshly initialised encoder (train mode) that outputs ``embed_dim`` features.

    ``image_size`` is the frame side the network sees: it sizes SmallConv's flatten and CLIP's
    position embedding (its preprocessing resizes to it). ResNets pool globally and take any
    size. ``embed_dim=None`` leaves a ResNet's ``fc`` the identity (512 / 2048 features).
    """
    if name not in ENCODERS:
        raise GcrError(f"unknown encoder {name!r}; choose from {sorted(ENCODERS)}")
    if embed_dim is None and not name.startswith("resnet"):
        raise GcrError(f"encoder {name!r} needs an int embed_dim (only ResNets can leave fc as the identity)")
    if embed_dim is not None and embed_dim < 1:
        raise GcrError(f"embed_dim must be a positive int, got {embed_dim}")
    if image_size < 8:
        raise GcrError(f"image_size must be at least 8 pixels, got {image_size}")
    return ENCODERS[name](embed_dim, image_size)


def encoder_from_spec(spec: dict, preprocess: Preprocess | dict | None = None) -> Encoder:
    """The architecture :meth:`Encoder.spec` describes, freshly initialised, with ``preprocess``."""
    spec = dict(spec)
    kind = spec.pop("kind", None)
    if isinstance(preprocess, dict):
        preprocess = Preprocess(**preprocess)
    if kind == "small_conv":
        enc = SmallConv(spec["embed_dim"], spec["image_size"], tuple(spec["channels"]), tuple(spec["strides"]))
    elif kind == "resnet":
        enc = ResNet(spec["depth"], fc_out=spec.get("fc_out"), name=spec.get("name"))
    elif kind == "clip_rn50":
        enc = CLIPResNet50(
            spec["width"], tuple(spec["layers"]), spec["output_dim"], spec.get("heads"), spec["input_resolution"]
        )
    else:
        raise GcrError(
            f"unknown encoder kind {kind!r} in a checkpoint spec; expected small_conv, resnet or clip_rn50 "
            "(the checkpoint was written by a newer gcr?)"
        )
    if preprocess is not None:
        enc.preprocess = preprocess
    return enc
