"""The detector goal classifier: the mask rule on synthetic masks, and tiny real models end to end."""

import json

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.goals.base import describe, load_classifier
from gcr.goals.detector import DetectorGoal, box_mask, mask_rule


def blob(h, w, rows, cols):
    m = np.zeros((h, w), bool)
    m[rows[0] : rows[1], cols[0] : cols[1]] = True
    return m


def test_mask_rule_position_and_size():
    bowl = (0.5, 0.5, 1.0, 1.0)  # bottom-right quarter
    inside = blob(40, 40, (25, 35), (25, 35))
    v = mask_rule(inside, bowl, min_inside=0.9)
    assert v.success and v.inside == 1.0 and v.area == pytest.approx(100 / 1600)
    outside = blob(40, 40, (0, 10), (0, 10))
    assert not mask_rule(outside, bowl).success and mask_rule(outside, bowl).inside == 0.0
    half = blob(40, 40, (25, 35), (15, 25))  # straddles x = 20
    assert mask_rule(half, bowl, min_inside=0.5).success
    assert not mask_rule(half, bowl, min_inside=0.6).success
    # Size bounds: an open drawer shows a large interior, a closed one a sliver.
    full = (0.0, 0.0, 1.0, 1.0)
    assert not mask_rule(inside, full, min_area=0.1, min_inside=0.0).success
    assert mask_rule(blob(40, 40, (0, 20), (0, 40)), full, min_area=0.4, max_area=0.6).success
    assert not mask_rule(blob(40, 40, (0, 40), (0, 40)), full, max_area=0.9).success


def test_empty_mask_never_passes_and_shape_is_checked():
    v = mask_rule(np.zeros((8, 8), bool), (0, 0, 1, 1), min_area=0.0, min_inside=0.0)
    assert not v.success and v.area == 0.0
    with pytest.raises(GcrError, match=r"\(H, W\)"):
        mask_rule(np.zeros((1, 8, 8), bool), (0, 0, 1, 1))


def test_box_mask_clips_to_the_image():
    m = box_mask((-3.0, 2.2, 5.5, 100.0), (10, 8))
    assert m.shape == (10, 8) and m[2:, :6].all() and not m[:2].any() and not m[:, 6:].any()


def write_folder(path, model_type, files):
    path.mkdir()
    (path / "config.json").write_text(json.dumps({"model_type": model_type}))
    for f in files:
        (path / f).write_text("{}")


def test_setup_errors_name_the_folder_and_missing_files(tmp_path):
    with pytest.raises(GcrError, match="detector_path=DIR"):
        load_classifier("detector", "pick_cube", {})
    with pytest.raises(GcrError, match=f"{tmp_path / 'nope'}: no such folder"):
        load_classifier("detector", "pick_cube", {"detector_path": str(tmp_path / "nope")})
    write_folder(tmp_path / "half", "grounding-dino", ["processor_config.json"])
    with pytest.raises(GcrError, match=r"half lacks model\.safetensors.*tokenizer") as e:
        load_classifier("detector", "pick_cube", {"detector_path": str(tmp_path / "half")})
    assert "huggingface-cli download IDEA-Research/grounding-dino-tiny" in str(e.value)
    write_folder(tmp_path / "sam", "sam", ["model.safetensors", "preprocessor_config.json", "tokenizer.json"])
    with pytest.raises(GcrError, match="holds a 'sam' model, expected 'grounding-dino'"):
        load_classifier("detector", "pick_cube", {"detector_path": str(tmp_path / "sam")})
    with pytest.raises(GcrError, match="unknown option.*promt"):
        load_classifier("detector", "pick_cube", {"promt": "a cube"})
    with pytest.raises(GcrError, match="region"):
        load_classifier("detector", "pick_cube", {"region": "0.5,0.5,0.2"})
    with pytest.raises(GcrError, match="min_inside"):
        load_classifier("detector", "pick_cube", {"min_inside": 2})


def steps_with(images):
    return [
        {"images": im, "proprio": np.zeros(3, np.float32), "sim_success": None, "episode": 0, "t": t}
        for t, im in enumerate(images)
    ]


def test_tiny_models_end_to_end(tiny_models):
    gdino, sam = tiny_models
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    opts = {
        "detector_path": str(gdino),
        "sam_path": str(sam),
        "prompt": "A plushie",
        "camera": "front",
        "region": "0,0,1,1",
        "min_inside": 0.0,
        "box_threshold": 0.0,
        "text_threshold": 0.0,
    }
    clf = load_classifier("detector", "pick_cube", opts)
    assert isinstance(clf, DetectorGoal) and clf.text == "a plushie."
    info = describe(clf)
    assert info["name"] == "detector" and info["cameras"] == ["front"] and info["options"]["prompt"] == "A plushie"
    boxes, scores = clf.detect([img])[0]
    assert 1 <= len(boxes) <= 3 and np.all(np.diff(scores) <= 0)  # best first, max_detections
    masks = clf.segment(img, boxes)
    assert len(masks) == len(boxes) and masks[0].shape == (48, 64) and masks[0].dtype == bool
    expected = any(v.success for v in clf.verdicts(img))
    assert clf.classify(steps_with([{"front": img}, {"front": img}])) == [expected, expected]
    assert clf.stats()["queries"] == 2 and clf.stats()["detections"] >= 2

    # No detection above the threshold: not reached, counted.
    strict = load_classifier("detector", "pick_cube", {**opts, "box_threshold": 1.0})
    assert strict.classify(steps_with([{"front": img}])) == [False] and strict.stats()["no_detection"] == 1


def test_box_masks_without_sam_and_bad_queries_are_counted(tiny_models):
    gdino, _ = tiny_models
    img = np.random.default_rng(1).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    clf = load_classifier(
        "detector",
        "pick_cube",
        {"detector_path": str(gdino), "box_threshold": 0.0, "text_threshold": 0.0, "min_inside": 0.0},
    )
    assert clf.sam is None
    # A box has pixels, and the whole image is the region: success.
    good = {"front": img}
    labels = clf.classify(
        steps_with([good, {"wrist": img}, {"front": img[..., 0]}, {"front": img.astype(float)}, good])
    )
    assert labels == [True, False, False, False, True]
    assert clf.stats()["bad_input"] == 3 and clf.stats()["queries"] == 5
    # A step seen before (the actor re-sends a batch that timed out) is answered from memory.
    assert clf.classify(steps_with([good])) == [True] and clf.stats()["cached"] == 1
    # A model failure mid-batch is counted, not raised out of classify.
    clf.detect = lambda images: (_ for _ in ()).throw(RuntimeError("boom"))
    assert clf.classify(steps_with([{"front": img[::-1].copy()}])) == [False] and clf.stats()["errors"] == 1


def test_hub_layout_with_preprocessor_config_loads(tiny_models, tmp_path):
    """Folders as `huggingface-cli download` leaves them: preprocessor_config.json (with processor_class)
    instead of the processor_config.json that transformers 5 writes."""
    import shutil

    folders = []
    for src in tiny_models:
        dst = shutil.copytree(src, tmp_path / src.name)
        pc = json.loads((dst / "processor_config.json").read_text())
        (dst / "preprocessor_config.json").write_text(
            json.dumps({**pc["image_processor"], "processor_class": pc["processor_class"]})
        )
        (dst / "processor_config.json").unlink()
        folders.append(dst)
    clf = load_classifier(
        "detector",
        "pick_cube",
        {"detector_path": str(folders[0]), "sam_path": str(folders[1]), "box_threshold": 0.0, "text_threshold": 0.0},
    )
    img = np.random.default_rng(2).integers(0, 255, (40, 50, 3), dtype=np.uint8)
    assert len(clf.classify(steps_with([{"front": img}]))) == 1 and clf.stats()["detections"] >= 1
