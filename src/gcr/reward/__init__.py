"""The GCR reward model: state similarity, its losses (``gcr.reward.losses``) and shaping."""
