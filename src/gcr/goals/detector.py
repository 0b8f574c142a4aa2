"""Open-vocabulary detection + segmentation + a mask rule: the paper's plushie and drawer checks.

Grounding DINO finds the object a text prompt names; SAM turns each box into a mask; the step
reached the goal when a mask lies where the goal puts it (mostly inside a region of the image)
and has the size the goal implies (an open drawer shows a large interior). Both models load
through Hugging Face ``transformers`` from folders the user downloaded, never from the hub at
run time::

    huggingface-cli download IDEA-Research/grounding-dino-tiny --local-dir models/gdino
    huggingface-cli download facebook/sam-vit-base --local-dir models/sam
    gcr train ... --goal-classifier detector --goal-option detector_path=models/gdino \\
        --goal-option sam_path=models/sam --goal-option prompt="a plushie" \\
        --goal-option region=0.3,0.5,0.7,1.0 --goal-option min_inside=0.8

Without ``sam_path`` the detection box itself is the mask (faster, coarser).
"""

from __future__ import annotations

import inspect
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcr.errors import GcrError
from gcr.goals.common import PluginBase, options_to_config, parse_fractions

__all__ = ["DetectorConfig", "DetectorGoal", "MaskVerdict", "box_mask", "mask_rule"]


@dataclass
class DetectorConfig:
    #: Folder with a Grounding DINO model + processor (config.json, model.safetensors, tokenizer).
    detector_path: str | None = None
    #: Folder with a SAM model + processor; None: the detection box is the mask.
    sam_path: str | None = None
    #: What to find; Grounding DINO wants lower case ending in "." (added if missing).
    prompt: str = "an object"
    camera: str = "front"
    #: Goal region as x0,y0,x1,y1 fractions of the image (0,0 top left).
    region: str = "0,0,1,1"
    #: Mask area bounds as fractions of the image.
    min_area: float = 0.0
    max_area: float = 1.0
    #: Fraction of the mask that must lie inside the region.
    min_inside: float = 0.5
    box_threshold: float = 0.35
    text_threshold: float = 0.25
    #: Detections (best first) tried against the rule; any one passing is success.
    max_detections: int = 3
    device: str = "cpu"


@dataclass(frozen=True)
class MaskVerdict:
    success: bool
    area: float  # mask pixels / image pixels
    inside: float  # mask pixels inside the region / mask pixels (0 for an empty mask)


def mask_rule(
    mask: np.ndarray,
    region: tuple[float, float, float, float],
    min_area: float = 0.0,
    max_area: float = 1.0,
    min_inside: float = 0.5,
) -> MaskVerdict:
    """Is a boolean (H, W) mask of the right size and mostly inside ``region`` (x0, y0, x1, y1 fractions)?

    An empty mask never passes, whatever the bounds: no object seen is no goal reached.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise GcrError(f"mask_rule takes one (H, W) mask, got shape {mask.shape}")
    h, w = mask.shape
    x0, y0, x1, y1 = region
    c0, c1 = int(round(x0 * w)), int(round(x1 * w))
    r0, r1 = int(round(y0 * h)), int(round(y1 * h))
    total = int(mask.sum())
    if total == 0:
        return MaskVerdict(False, 0.0, 0.0)
    inside = int(mask[r0:r1, c0:c1].sum()) / total
    area = total / mask.size
    ok = min_area <= area <= max_area and inside >= min_inside
    return MaskVerdict(bool(ok), float(area), float(inside))


def box_mask(box: Any, shape: tuple[int, int]) -> np.ndarray:
    """The pixels of an (x0, y0, x1, y1) box in pixel coordinates as a boolean (H, W) mask."""
    h, w = shape
    x0, y0, x1, y1 = (float(v) for v in box)
    m = np.zeros((h, w), bool)
    m[max(0, int(np.floor(y0))) : min(h, int(np.ceil(y1))), max(0, int(np.floor(x0))) : min(w, int(np.ceil(x1)))] = True
    return m


_WEIGHTS = ("model.safetensors", "model.safetensors.index.json")
_PROCESSOR = ("processor_config.json", "preprocessor_config.json")
_TOKENIZER = ("tokenizer.json", "vocab.txt")


def check_model_folder(path: str | None, option: str, model_type: str, needs_tokenizer: bool, repo: str) -> Path:
    """A clear GcrError naming the folder and each missing file, before transformers sees it."""
    fix = f"download it with `huggingface-cli download {repo} --local-dir DIR` and pass --goal-option {option}=DIR"
    if not path:
        raise GcrError(f"the detector goal classifier needs --goal-option {option}=DIR; {fix}")
    folder = Path(path).expanduser()
    if not folder.is_dir():
        raise GcrError(f"{option}={folder}: no such folder; {fix}")
    missing = []
    if not (folder / "config.json").is_file():
        missing.append("config.json")
    if not any((folder / f).is_file() for f in _WEIGHTS):
        missing.append(" or ".join(_WEIGHTS) + " (safetensors weights; pickled .bin files are not loaded)")
    if not any((folder / f).is_file() for f in _PROCESSOR):
        missing.append(" or ".join(_PROCESSOR))
    if needs_tokenizer and not any((folder / f).is_file() for f in _TOKENIZER):
        missing.append(" or ".join(_TOKENIZER) + " (the text tokenizer)")
    if missing:
        raise GcrError(f"{option}={folder} lacks {'; '.join(missing)}; {fix}")
    try:
        found = json.loads((folder / "config.json").read_text()).get("model_type")
    except (OSError, ValueError) as e:
        raise GcrError(f"{folder / 'config.json'}: not readable JSON ({e}); {fix}") from None
    if found != model_type:
        raise GcrError(f"{option}={folder} holds a {found!r} model, expected {model_type!r}; {fix}")
    return folder


def _load(loader, folder: Path, what: str, **kwargs):
    try:
        return loader(str(folder), local_files_only=True, **kwargs)
    except (OSError, ValueError, KeyError) as e:
        raise GcrError(f"cannot load the {what} from {folder}: {e}") from None


class DetectorGoal(PluginBase):
    """Grounding DINO boxes → SAM masks → :func:`mask_rule`; any passing detection is success."""

    name = "detector"
    extra_counters = ("detections", "no_detection")
    cache_size = 4096

    def setup(self, task: str, **options: Any) -> None:
        cfg = options_to_config(DetectorConfig, options, self.name)
        self.region = parse_fractions(cfg.region, 4, "detector option region (x0,y0,x1,y1)")
        if not (self.region[0] < self.region[2] and self.region[1] < self.region[3]):
            raise GcrError(f"detector option region={cfg.region!r}: needs x0 < x1 and y0 < y1")
        for key in ("min_area", "max_area", "min_inside", "box_threshold", "text_threshold"):
            if not 0.0 <= getattr(cfg, key) <= 1.0:
                raise GcrError(f"detector option {key}={getattr(cfg, key)} must be a fraction in [0, 1]")
        if cfg.min_area > cfg.max_area:
            raise GcrError(f"detector options min_area={cfg.min_area} > max_area={cfg.max_area}: no mask can pass")
        if cfg.max_detections < 1:
            raise GcrError(f"detector option max_detections={cfg.max_detections} must be >= 1")
        prompt = cfg.prompt.strip().lower()
        if not prompt:
            raise GcrError("detector option prompt is empty; name the object, e.g. prompt='a plushie'")
        self.text = prompt if prompt.endswith(".") else prompt + "."
        gd = check_model_folder(
            cfg.detector_path, "detector_path", "grounding-dino", True, "IDEA-Research/grounding-dino-tiny"
        )
        sam = (
            None
            if cfg.sam_path is None
            else check_model_folder(cfg.sam_path, "sam_path", "sam", False, "facebook/sam-vit-base")
        )
        import torch

        try:
            from transformers import AutoProcessor, GroundingDinoForObjectDetection, SamModel, SamProcessor
        except ImportError as e:
            raise GcrError(
                f"the detector goal classifier needs Hugging Face transformers ({e}); install it with "
                "pip install 'gcr[detector]'"
            ) from None

        self.torch = torch
        self.device = torch.device(cfg.device)
        self.det_processor = _load(AutoProcessor.from_pretrained, gd, "Grounding DINO processor")
        self.detector = (
            _load(GroundingDinoForObjectDetection.from_pretrained, gd, "Grounding DINO model", use_safetensors=True)
            .to(self.device)
            .eval()
        )
        self.sam = self.sam_processor = None
        if sam is not None:
            self.sam_processor = _load(SamProcessor.from_pretrained, sam, "SAM processor")
            self.sam = _load(SamModel.from_pretrained, sam, "SAM model", use_safetensors=True).to(self.device).eval()
        self.cameras = (cfg.camera,)
        self.cfg, self.task = cfg, task

    # -- the models, one image batch at a time ------------------------------------------------

    def detect(self, images: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per image: (boxes (N, 4) in pixels, scores (N,)), best first, at most max_detections."""
        from PIL import Image

        torch = self.torch
        inputs = self.det_processor(
            images=[Image.fromarray(im) for im in images], text=[self.text] * len(images), return_tensors="pt"
        ).to(self.device)
        with torch.inference_mode():
            outputs = self.detector(**inputs)
        post = self.det_processor.post_process_grounded_object_detection
        # transformers < 4.51 names the box threshold box_threshold, later versions threshold.
        key = "threshold" if "threshold" in inspect.signature(post).parameters else "box_threshold"
        results = post(
            outputs,
            inputs["input_ids"],
            text_threshold=self.cfg.text_threshold,
            target_sizes=[im.shape[:2] for im in images],
            **{key: self.cfg.box_threshold},
        )
        out = []
        for r in results:
            scores = r["scores"].float().cpu().numpy()
            order = np.argsort(-scores)[: self.cfg.max_detections]
            out.append((r["boxes"].float().cpu().numpy()[order], scores[order]))
        return out

    def segment(self, image: np.ndarray, boxes: np.ndarray) -> list[np.ndarray]:
        """One boolean (H, W) mask per box: SAM's, or the box itself without SAM."""
        if self.sam is None:
            return [box_mask(b, image.shape[:2]) for b in boxes]
        from PIL import Image

        torch = self.torch
        inputs = self.sam_processor(
            images=Image.fromarray(image), input_boxes=[[[float(v) for v in b] for b in boxes]], return_tensors="pt"
        ).to(self.device)
        with torch.inference_mode():
            outputs = self.sam(**inputs, multimask_output=False)
        masks = self.sam_processor.image_processor.post_process_masks(
            outputs.pred_masks.cpu(), inputs["original_sizes"].cpu(), inputs["reshaped_input_sizes"].cpu()
        )[0]
        return [m[0].numpy().astype(bool) for m in masks]  # (boxes, 1, H, W) → one (H, W) per box

    # -- the plug-in interface ----------------------------------------------------------------

    def verdicts(self, image: np.ndarray) -> list[MaskVerdict]:
        """The mask rule's verdict for each detection in one image (for inspection and tests)."""
        boxes, _ = self.detect([image])[0]
        if not len(boxes):
            return []
        return [
            mask_rule(m, self.region, self.cfg.min_area, self.cfg.max_area, self.cfg.min_inside)
            for m in self.segment(image, boxes)
        ]

    def classify(self, steps) -> list[bool]:
        labels = [False] * len(steps)
        by_shape: dict[tuple, list[tuple[int, np.ndarray, tuple]]] = {}
        for i, s in enumerate(steps):
            if (f := self.frame(s, self.cfg.camera)) is None:
                continue
            key = self.answer_key(s, f)
            if (known := self.recall(key)) is not None:
                labels[i] = known
            else:  # one detector pass per image size (frames of one camera normally share one)
                by_shape.setdefault(f.shape, []).append((i, f, key))
        for group in by_shape.values():
            try:
                for (i, image, key), (boxes, _) in zip(group, self.detect([f for _, f, _ in group])):
                    self.count("detections", len(boxes))
                    if not len(boxes):
                        self.count("no_detection")
                    else:
                        labels[i] = any(
                            mask_rule(m, self.region, self.cfg.min_area, self.cfg.max_area, self.cfg.min_inside).success
                            for m in self.segment(image, boxes)
                        )
                    self.remember(key, labels[i])
            except Exception as e:  # noqa: BLE001 - one bad batch must not stop the role (labels stay False)
                self.failed(f"detection on {len(group)} frame(s)", e)
        return self.finish(labels, steps)
