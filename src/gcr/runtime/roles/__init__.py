"""The five processes of a ``gcr train`` run, each a role function ``run(ctx, run_dir, addresses)``.

=================  ====================================================================  =====================
role               does                                                                  binds
=================  ====================================================================  =====================
actor              steps the env with the latest policy; logs transitions for the        nothing (robot PC)
                   learner to pull, asks the goal classifier for rewards, logs failed
                   episodes' final frames for the reward learner
learner            SAC / DrQ / RLPD updates; pulls and stores transitions,               transitions,
                   asks the predictor for Φ of new and stale frames; publishes weights    actor_weights,
                                                                                          reward_values
reward_learner     fine-tunes the GCR model on passive videos + the negative buffer;     reward_checkpoints,
                   publishes checkpoints                                                 negatives
reward_predictor   Φ(frame) with the latest reward checkpoint, for the learner           reward_frames
goal_classifier    extrinsic reward: the simulator's success, or a plug-in detector/VLM  goal_classifier
=================  ====================================================================  =====================

Where Φ comes from: the learner stores every transition unlabelled, sends the reward camera's
frames to the predictor, and samples with ``require_phi`` (shaped rewards only use labelled
transitions). When a new reward checkpoint arrives the learner asks for the stored frames
again, oldest label first; a label more than ``learner.phi_max_lag`` checkpoints old is
discarded, so the staleness of any Φ used in an update is bounded (and reported in the CSV);
:mod:`gcr.reward.labelling` holds that logic.

Every role reads the run's ``config.json`` (:class:`gcr.config.TrainConfig`),
beats to the orchestrator's heartbeat monitor with its counters as status, and keeps what it
must not lose under ``RUN/<role>/``. Start one alone with ``gcr serve ROLE --run RUN``.
"""

from gcr.runtime.roles.common import ROLE_TARGETS, RoleBase, addresses_for

__all__ = ["ROLE_TARGETS", "RoleBase", "addresses_for"]
