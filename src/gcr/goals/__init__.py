"""Goal classifiers for robots without a simulator's success flag (``--goal-classifier NAME``).

- ``detector``: Grounding DINO + SAM and a mask rule (:mod:`gcr.goals.detector`).
- ``vlm``: a yes/no question to an OpenAI-compatible vision-language model (:mod:`gcr.goals.vlm`).
- ``classifier``: a small success classifier trained on labelled frames with ``gcr goal train``
  (:mod:`gcr.goals.classifier`).
- ``human``: the operator's success key on a teleop device (:mod:`gcr.teleop.human_goal`).

Each module is imported only when its classifier is chosen, so heavy dependencies
(transformers) stay optional.
"""

#: Short names accepted by ``load_classifier`` next to ``sim`` and ``module:Class``.
PLUGINS = {
    "detector": "gcr.goals.detector:DetectorGoal",
    "vlm": "gcr.goals.vlm:VLMGoal",
    "classifier": "gcr.goals.classifier:LearnedGoal",
    "human": "gcr.teleop.human_goal:HumanGoal",
}

__all__ = ["PLUGINS"]
