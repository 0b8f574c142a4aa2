"""Loading VIP / LIV / R3M / torchvision files: files written in the real key layouts from our own
models load back to identical outputs, and every broken file fails with a GcrError naming it."""

import argparse

import pytest
import torch

from gcr.errors import GcrError
from gcr.reward.checkpoints import detect_kind, load_pretrained
from gcr.reward.encoders import CLIP, IMAGENET, CLIPResNet50, ResNet, SmallConv

torch.set_num_threads(1)


def _randomise(model, seed=0):
    """Random weights *and* BatchNorm statistics, so a mis-mapped tensor changes the output."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if not t.is_floating_point():
                continue
            if name.endswith("running_var"):
                t.copy_(torch.rand(t.shape, generator=g) + 0.5)
            else:
                t.copy_(torch.randn(t.shape, generator=g) * (0.05 if t.ndim > 1 else 0.2))
    return model.eval()


def _same_outputs(a, b, x):
    with torch.no_grad():
        return torch.equal(a.eval()(x), b.eval()(x))


def _vip_file(model, path, module=True):
    pre = "module." if module else ""
    torch.save({"vip": {f"{pre}convnet.{k}": v for k, v in model.state_dict().items()}}, path)
    return path


def _liv_file(model, path, module=True):
    pre = "module." if module else ""
    sd = {f"{pre}model.visual.{k}": v for k, v in model.state_dict().items()}
    sd.update(
        {
            f"{pre}model.transformer.resblocks.0.attn.in_proj_weight": torch.zeros(6, 2),
            f"{pre}model.token_embedding.weight": torch.zeros(5, 2),
            f"{pre}model.logit_scale": torch.tensor(4.6),
        }
    )
    torch.save({"liv": sd}, path)
    return path


def _tiny_clip(seed=0):
    return _randomise(CLIPResNet50(width=8, output_dim=32, input_resolution=64), seed)


# --- round trips -----------------------------------------------------------------------------


def test_vip_full_size_round_trip(tmp_path):
    src = _randomise(ResNet(50, fc_out=1024))
    path = _vip_file(src, tmp_path / "model.pt")
    enc = load_pretrained(None, path)
    assert isinstance(enc, ResNet) and enc.name == "resnet50" and enc.embed_dim == 1024
    assert not enc.training and enc.preprocess == IMAGENET
    assert _same_outputs(src, enc, torch.randn(1, 3, 224, 224))


@pytest.mark.parametrize("module", [True, False])
def test_liv_with_and_without_module_prefix(tmp_path, module):
    src = _tiny_clip()
    enc = load_pretrained("clip_rn50", _liv_file(src, tmp_path / "model.pt", module))
    assert isinstance(enc, CLIPResNet50) and enc.embed_dim == 32 and enc.attnpool.num_heads == 4
    assert enc.preprocess.mean == CLIP.mean and enc.preprocess.crop == 64  # CLIP statistics at its resolution
    assert _same_outputs(src, enc, torch.randn(2, 3, 64, 64))


def test_liv_full_size_layout(tmp_path):
    src = CLIPResNet50()
    enc = load_pretrained(None, _liv_file(src, tmp_path / "model.pt"))
    assert enc.preprocess == CLIP and enc.embed_dim == 1024 and enc.attnpool.num_heads == 32
    got, want = enc.state_dict(), src.state_dict()
    assert got.keys() == want.keys()
    assert all(torch.equal(got[k], want[k]) for k in want)


def test_liv_half_precision_weights_load_as_float32(tmp_path):
    src = _tiny_clip()
    path = tmp_path / "half.pt"
    torch.save(
        {
            "liv": {
                f"module.model.visual.{k}": (v.half() if v.is_floating_point() else v)
                for k, v in src.state_dict().items()
            }
        },
        path,
    )
    enc = load_pretrained(None, path)
    assert enc.conv1.weight.dtype == torch.float32
    assert torch.equal(enc.conv1.weight, src.conv1.weight.half().float())


@pytest.mark.parametrize("depth, dim", [(18, 512), (34, 512)])
def test_r3m_depth_from_keys_and_language_head_ignored(tmp_path, depth, dim):
    src = _randomise(ResNet(depth))
    sd = {f"module.convnet.{k}": v for k, v in src.state_dict().items()}
    sd["module.lang_enc.model.embeddings.word_embeddings.weight"] = torch.zeros(4, 2)
    sd["module.lang_rew.0.weight"] = torch.zeros(2, 2)
    torch.save({"r3m": sd}, tmp_path / "model.pt")
    enc = load_pretrained(None, tmp_path / "model.pt")
    assert enc.name == f"resnet{depth}" and enc.embed_dim == dim and enc.preprocess == IMAGENET
    assert _same_outputs(src, enc, torch.randn(1, 3, 64, 64))


def test_r3m_resnet50_self_trained_snapshot_without_module(tmp_path):
    src = _randomise(ResNet(50))
    torch.save({"r3m": {f"convnet.{k}": v for k, v in src.state_dict().items()}}, tmp_path / "r3m.pt")
    enc = load_pretrained("resnet50", tmp_path / "r3m.pt", kind="r3m")
    assert enc.embed_dim == 2048 and isinstance(enc.fc, torch.nn.Identity)
    assert _same_outputs(src, enc, torch.randn(1, 3, 64, 64))


@pytest.mark.parametrize("module", [True, False])
def test_plain_torchvision_state_dict(tmp_path, module):
    src = _randomise(ResNet(18, fc_out=1000))
    sd = {("module." if module else "") + k: v for k, v in src.state_dict().items()}
    torch.save(sd, tmp_path / "resnet18.pth")
    assert detect_kind(sd) == "torchvision"
    enc = load_pretrained(None, tmp_path / "resnet18.pth")
    assert enc.embed_dim == 1000 and enc.preprocess == IMAGENET
    assert _same_outputs(src, enc, torch.randn(1, 3, 64, 64))


def test_loads_into_a_given_encoder_in_place(tmp_path):
    src, dst = _randomise(ResNet(18), 1), ResNet(18, preprocess=CLIP).train()
    torch.save(src.state_dict(), tmp_path / "w.pt")
    out = load_pretrained(dst, tmp_path / "w.pt", kind="torchvision")
    assert out is dst and not dst.training and dst.preprocess == IMAGENET
    assert _same_outputs(src, dst, torch.randn(1, 3, 64, 64))


def test_missing_batchnorm_counters_are_fine(tmp_path):
    src = _randomise(ResNet(18))
    torch.save({k: v for k, v in src.state_dict().items() if not k.endswith("num_batches_tracked")}, tmp_path / "w.pt")
    assert _same_outputs(src, load_pretrained(None, tmp_path / "w.pt"), torch.randn(1, 3, 64, 64))


# --- broken files ----------------------------------------------------------------------------


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(GcrError, match="does not exist") as err:
        load_pretrained(None, tmp_path / "nope.pt")
    assert "nope.pt" in str(err.value)
    with pytest.raises(GcrError, match="directory"):
        load_pretrained(None, tmp_path)


def test_random_bytes_truncated_and_empty_files(tmp_path):
    (tmp_path / "random.pt").write_bytes(torch.randint(0, 256, (4096,), dtype=torch.uint8).numpy().tobytes())
    torch.save({"vip": {"module.convnet.conv1.weight": torch.zeros(1000)}}, tmp_path / "full.pt")
    data = (tmp_path / "full.pt").read_bytes()
    (tmp_path / "truncated.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "empty.pt").write_bytes(b"")
    (tmp_path / "text.pt").write_text("<html>404 Not Found</html>")
    for name in ("random.pt", "truncated.pt", "empty.pt", "text.pt"):
        with pytest.raises(GcrError, match="not a readable PyTorch checkpoint") as err:
            load_pretrained(None, tmp_path / name)
        assert name in str(err.value) and "again" in str(err.value)


def test_pickled_objects_are_refused_not_executed(tmp_path):
    torch.save({"vip": {}, "args": argparse.Namespace(lr=1e-4)}, tmp_path / "obj.pt")
    with pytest.raises(GcrError, match="argparse.Namespace") as err:
        load_pretrained(None, tmp_path / "obj.pt")
    assert "obj.pt" in str(err.value) and "weights_only=False" in str(err.value)


def test_unexpected_structure_lists_found_and_expected_keys(tmp_path):
    torch.save({"model": {}, "step": 3}, tmp_path / "other.pt")
    with pytest.raises(GcrError, match="cannot tell") as err:
        load_pretrained(None, tmp_path / "other.pt")
    msg = str(err.value)
    assert "model, step" in msg and "'vip'" in msg and "'liv'" in msg and "other.pt" in msg
    torch.save(torch.zeros(3), tmp_path / "tensor.pt")
    with pytest.raises(GcrError, match="holds a Tensor"):
        load_pretrained(None, tmp_path / "tensor.pt")
    _liv_file(_tiny_clip(), tmp_path / "liv.pt")
    with pytest.raises(GcrError, match="not a vip snapshot") as err:
        load_pretrained(None, tmp_path / "liv.pt", kind="vip")
    assert "found top-level keys [liv]" in str(err.value)
    torch.save({"vip": {"module.other.weight": torch.zeros(2)}}, tmp_path / "empty_vip.pt")
    with pytest.raises(GcrError, match="'module.convnet.'"):
        load_pretrained(None, tmp_path / "empty_vip.pt")
    with pytest.raises(GcrError, match="unknown checkpoint kind"):
        load_pretrained(None, tmp_path / "liv.pt", kind="dino")


def test_missing_and_unexpected_keys_are_counted(tmp_path):
    sd = {f"module.convnet.{k}": v for k, v in ResNet(18).state_dict().items()}
    dropped = [k for k in sd if k.startswith("module.convnet.layer4.")]
    for k in dropped:
        del sd[k]
    for i in range(12):
        sd[f"module.convnet.extra{i}.weight"] = torch.zeros(1)
    torch.save({"vip": sd}, tmp_path / "bad.pt")
    with pytest.raises(GcrError) as err:
        load_pretrained(ResNet(18), tmp_path / "bad.pt")
    msg = str(err.value)
    n_missing = len([k for k in dropped if not k.endswith("num_batches_tracked")])
    assert f"{n_missing} missing" in msg and "layer4.0.conv1.weight" in msg
    assert "12 unexpected" in msg and "extra0.weight" in msg and "and 2 more" in msg
    assert "module.convnet." in msg and "bad.pt" in msg


def test_shape_mismatch_names_the_key_and_both_shapes(tmp_path):
    torch.save(
        {"vip": {f"module.convnet.{k}": v for k, v in ResNet(18, fc_out=64).state_dict().items()}},
        tmp_path / "vip18.pt",
    )
    with pytest.raises(GcrError, match=r"fc.weight: file \(64, 512\) vs model \(128, 512\)"):
        load_pretrained(ResNet(18, fc_out=128), tmp_path / "vip18.pt")
    # Without an encoder the shapes come from the file.
    assert load_pretrained(None, tmp_path / "vip18.pt").embed_dim == 64


def test_wrong_architecture_name_or_encoder(tmp_path):
    torch.save(ResNet(18).state_dict(), tmp_path / "r18.pt")
    with pytest.raises(GcrError, match="holds a ResNet-18.*'resnet50' was asked for.*pass 'resnet18'"):
        load_pretrained("resnet50", tmp_path / "r18.pt")
    with pytest.raises(GcrError, match="unknown encoder"):
        load_pretrained("vit", tmp_path / "r18.pt")
    with pytest.raises(GcrError, match="do not fit encoder 'small_conv'"):
        load_pretrained(SmallConv(), tmp_path / "r18.pt")
    _liv_file(_tiny_clip(), tmp_path / "liv.pt")
    with pytest.raises(GcrError, match="CLIP ResNet image tower"):
        load_pretrained("resnet50", tmp_path / "liv.pt")
