"""Encoders: preprocessing that refuses ambiguous input, the public key layouts and sizes, speed."""

import json
import time

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from gcr.errors import GcrError
from gcr.reward.encoders import (
    CLIP,
    CLIP_MEAN,
    CLIP_STD,
    ENCODERS,
    IMAGENET,
    IMAGENET_MEAN,
    IMAGENET_STD,
    SMALL,
    CLIPResNet50,
    Encoder,
    Preprocess,
    ResNet,
    SmallConv,
    build_encoder,
)

torch.set_num_threads(1)


def _frames(b=2, h=84, w=84, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (b, h, w, 3), dtype=np.uint8)


# --- preprocessing ---------------------------------------------------------------------------


def test_imagenet_resizes_84_to_256_then_crops_224():
    x = IMAGENET(_frames(2, 84, 84))
    assert x.shape == (2, 3, 224, 224) and x.dtype == torch.float32


def test_resize_keeps_aspect_like_torchvision_and_crop_centres():
    x = Preprocess(255.0, resize=100, crop=None)(_frames(1, 50, 80))
    assert x.shape == (1, 3, 100, 160)  # shorter side → 100, longer int(100 * 80 / 50)
    assert CLIP(_frames(1, 120, 160)).shape == (1, 3, 224, 224)
    # A crop alone takes the middle: a frame whose centre is bright.
    f = np.zeros((1, 10, 10, 3), np.uint8)
    f[:, 3:7, 3:7] = 255
    out = Preprocess(255.0, None, 4, (0, 0, 0), (1, 1, 1))(f)
    assert torch.equal(out, torch.ones(1, 3, 4, 4))


def test_normalisation_matches_the_formula_per_channel():
    f = np.full((1, 8, 8, 3), 200, np.uint8)
    for pre, mean, std in ((IMAGENET, IMAGENET_MEAN, IMAGENET_STD), (CLIP, CLIP_MEAN, CLIP_STD)):
        out = pre(f)
        for c in range(3):
            assert out[0, c].mean().item() == pytest.approx((200 / 255 - mean[c]) / std[c], rel=1e-5)
    small = SMALL(np.stack([np.zeros((4, 4, 3), np.uint8), np.full((4, 4, 3), 255, np.uint8)]))
    assert small.shape == (2, 3, 4, 4)
    assert torch.allclose(small[0], torch.full((3, 4, 4), -1.0)) and torch.allclose(small[1], torch.ones(3, 4, 4))


def test_numpy_torch_and_flipped_frames_agree():
    f = _frames(2, 64, 64)
    assert torch.equal(IMAGENET(f), IMAGENET(torch.from_numpy(f)))
    flipped = f[:, ::-1]  # negative strides, as robosuite's upside-down images are fixed
    assert torch.equal(SMALL(flipped), SMALL(np.ascontiguousarray(flipped)))


@pytest.mark.parametrize(
    "frames, match",
    [
        (np.zeros((2, 84, 84, 3), np.float32), "dtype"),
        (torch.rand(2, 84, 84, 3), "dtype"),
        (np.zeros((2, 3, 84, 84), np.uint8), "channels-first"),
        (np.zeros((2, 84, 84, 2), np.uint8), "2 channels"),
        (np.zeros((2, 84, 84, 4), np.uint8), r"frames\[\.\.\., :3\]"),
        (np.zeros((84, 84, 3), np.uint8), "batch axis"),
        (np.zeros((84, 84), np.uint8), "shape"),
        ([np.zeros((84, 84, 3), np.uint8)], "np.stack"),
    ],
)
def test_bad_frames_name_the_expected_layout(frames, match):
    with pytest.raises(GcrError, match=match) as err:
        IMAGENET(frames)
    assert "(B, H, W, 3)" in str(err.value)


def test_bad_settings_and_impossible_crops():
    with pytest.raises(GcrError, match="mean/std"):
        Preprocess(mean=(0.5, 0.5))
    with pytest.raises(GcrError, match="input_scale"):
        Preprocess(input_scale=0)
    with pytest.raises(GcrError, match="resize"):
        Preprocess(crop=10)(_frames(1, 8, 8))


# --- SmallConv -------------------------------------------------------------------------------


def test_small_conv_embeds_any_size_and_trains():
    enc = build_encoder("small_conv")
    assert isinstance(enc, Encoder) and enc.name == "small_conv" and enc.preprocess == SMALL
    e = enc.embed(_frames(3))
    assert e.shape == (3, 128) and e.dtype == torch.float32
    assert enc.embed(_frames(2, 100, 120)).shape == (2, 128)  # pooled to the 84×84 grid
    e.pow(2).sum().backward()
    assert all(p.grad is not None for p in enc.parameters())
    assert build_encoder("small_conv", embed_dim=64, image_size=64).embed(_frames(1, 64, 64)).shape == (1, 64)


def test_small_conv_single_frame_latency():
    enc = SmallConv().eval()
    x = torch.randn(1, 3, 84, 84)
    with torch.inference_mode():
        for _ in range(5):
            enc(x)
        times = []
        for _ in range(30):
            t = time.perf_counter()
            enc(x)
            times.append(time.perf_counter() - t)
    ms = 1000 * float(np.median(times))
    print(f"small_conv 84x84 single-frame fp32 latency, 1 thread: {ms:.2f} ms")
    assert ms < 100  # a sanity bound only: the machine is shared


# --- ResNet: torchvision layout --------------------------------------------------------------


@pytest.mark.parametrize("depth, count", [(18, 11_689_512), (34, 21_797_672), (50, 25_557_032)])
def test_resnet_matches_torchvision_parameter_counts(depth, count):
    # torchvision's resnet{18,34,50}() with the 1000-class fc have exactly these many parameters.
    assert ResNet(depth, fc_out=1000).num_parameters() == count


def test_resnet_key_layout():
    keys18 = ResNet(18).state_dict().keys()
    for k in (
        "conv1.weight",
        "bn1.running_mean",
        "bn1.num_batches_tracked",
        "layer1.0.conv1.weight",
        "layer1.1.bn2.bias",
        "layer2.0.downsample.0.weight",
        "layer2.0.downsample.1.running_var",
        "layer4.1.conv2.weight",
    ):
        assert k in keys18
    assert "layer1.0.downsample.0.weight" not in keys18 and not any(k.startswith("fc.") for k in keys18)
    sd50 = ResNet(50, fc_out=1024).state_dict()
    assert sd50["layer1.0.conv3.weight"].shape == (256, 64, 1, 1)
    assert sd50["layer1.0.downsample.0.weight"].shape == (256, 64, 1, 1)
    assert sd50["layer2.0.conv2.weight"].shape == (128, 128, 3, 3)  # v1.5: stride on the 3×3
    assert sd50["fc.weight"].shape == (1024, 2048)
    assert ResNet(50, fc_out=1024).embed_dim == 1024 and ResNet(50).embed_dim == 2048


def test_resnet_outputs():
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        assert ResNet(18).eval()(x).shape == (1, 512)
        assert build_encoder("resnet18").eval().embed(_frames(1)).shape == (1, 128)
        assert build_encoder("resnet18", embed_dim=None).embed_dim == 512
    assert ResNet(18).preprocess == IMAGENET
    with pytest.raises(GcrError, match="depth"):
        ResNet(101)


# --- CLIP RN50 tower: CLIP layout ------------------------------------------------------------


def test_clip_rn50_full_size_layout_and_shapes():
    enc = CLIPResNet50()
    sd = enc.state_dict()
    assert enc.num_parameters() == 38_316_896  # CLIP RN50's visual tower: 38.3 M
    assert enc.attnpool.num_heads == 32 and enc.embed_dim == 1024 and enc.preprocess == CLIP
    shapes = {
        "conv1.weight": (32, 3, 3, 3),
        "conv2.weight": (32, 32, 3, 3),
        "conv3.weight": (64, 32, 3, 3),
        "bn3.running_var": (64,),
        "layer1.0.conv1.weight": (64, 64, 1, 1),
        "layer1.0.downsample.0.weight": (256, 64, 1, 1),
        "layer1.0.downsample.1.weight": (256,),
        "layer2.0.conv2.weight": (128, 128, 3, 3),
        "layer4.2.conv3.weight": (2048, 512, 1, 1),
        "attnpool.positional_embedding": (50, 2048),
        "attnpool.q_proj.weight": (2048, 2048),
        "attnpool.k_proj.bias": (2048,),
        "attnpool.v_proj.weight": (2048, 2048),
        "attnpool.c_proj.weight": (1024, 2048),
    }
    for k, s in shapes.items():
        assert tuple(sd[k].shape) == s, k
    # The avgpool in the shortcut has no parameters: there is no downsample.2.
    assert not any(".downsample.2." in k for k in sd)
    assert [len(getattr(enc, f"layer{i}")) for i in range(1, 5)] == [3, 4, 6, 3]


def _clip_attnpool_reference(pool, x):
    """CLIP's own formulation with F.multi_head_attention_forward, (HW+1, B, C) layout."""
    x = x.flatten(start_dim=2).permute(2, 0, 1)
    x = torch.cat([x.mean(dim=0, keepdim=True), x], dim=0) + pool.positional_embedding[:, None, :]
    out, _ = F.multi_head_attention_forward(
        query=x[:1],
        key=x,
        value=x,
        embed_dim_to_check=x.shape[-1],
        num_heads=pool.num_heads,
        q_proj_weight=pool.q_proj.weight,
        k_proj_weight=pool.k_proj.weight,
        v_proj_weight=pool.v_proj.weight,
        in_proj_weight=None,
        in_proj_bias=torch.cat([pool.q_proj.bias, pool.k_proj.bias, pool.v_proj.bias]),
        bias_k=None,
        bias_v=None,
        add_zero_attn=False,
        dropout_p=0.0,
        out_proj_weight=pool.c_proj.weight,
        out_proj_bias=pool.c_proj.bias,
        use_separate_proj_weight=True,
        training=False,
        need_weights=False,
    )
    return out.squeeze(0)


def test_clip_attention_pool_equals_clips_formulation():
    torch.manual_seed(0)
    enc = CLIPResNet50(width=8, output_dim=32, input_resolution=64).eval()
    feat = torch.randn(3, 256, 2, 2)
    with torch.no_grad():
        assert torch.allclose(enc.attnpool(feat), _clip_attnpool_reference(enc.attnpool, feat), atol=1e-5)


def test_clip_small_variant_forward_and_wrong_size():
    enc = CLIPResNet50(width=8, output_dim=32, input_resolution=64).eval()
    assert enc.attnpool.num_heads == 4
    with torch.no_grad():
        assert enc.embed(_frames(2, 84, 84)).shape == (2, 32)  # its preprocess resizes to 64
        with pytest.raises(GcrError, match="64×64 input"):
            enc(torch.randn(1, 3, 96, 96))


# --- registry --------------------------------------------------------------------------------


def test_build_encoder_names_and_errors():
    assert set(ENCODERS) == {"small_conv", "resnet18", "resnet34", "resnet50", "clip_rn50"}
    assert build_encoder("resnet34", embed_dim=None).embed_dim == 512
    clip = build_encoder("clip_rn50", embed_dim=16, image_size=64)
    assert clip.embed_dim == 16 and clip.preprocess.crop == 64
    assert build_encoder("resnet50", embed_dim=128).fc.weight.shape == (128, 2048)
    with pytest.raises(GcrError, match="small_conv") as err:
        build_encoder("vit_b16")
    assert "clip_rn50" in str(err.value) and "resnet18" in str(err.value)
    with pytest.raises(GcrError, match="embed_dim"):
        build_encoder("small_conv", embed_dim=None)


@pytest.mark.parametrize(
    "enc",
    [
        SmallConv(embed_dim=8, image_size=32, channels=(4, 8), strides=(2, 2)),
        ResNet(18, fc_out=8),
        CLIPResNet50(width=8, output_dim=16, input_resolution=64),
    ],
)
def test_spec_rebuilds_the_same_architecture(enc):
    from gcr.reward.encoders import encoder_from_spec

    back = encoder_from_spec(json.loads(json.dumps(enc.spec())), enc.preprocess)
    assert back.load_state_dict(enc.state_dict()) is not None and back.preprocess == enc.preprocess
    x = torch.zeros(1, 3, 64, 64) if isinstance(enc, CLIPResNet50) else torch.zeros(1, 3, 32, 32)
    with torch.no_grad():
        assert torch.equal(back.eval()(x), enc.eval()(x))
    with pytest.raises(GcrError, match="unknown encoder kind"):
        encoder_from_spec({"kind": "vit"})


def test_an_encoder_without_spec_cannot_be_checkpointed():
    from gcr.reward.encoders import Encoder

    class Custom(Encoder):
        pass

    with pytest.raises(GcrError, match="no spec"):
        Custom("custom", 8, SMALL).spec()
