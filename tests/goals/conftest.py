"""Tiny randomly initialised Grounding DINO and SAM folders, and a local chat-completions stub."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory):
    """(grounding_dino_dir, sam_dir) of tiny random models, saved as a user's downloads would be; built once."""
    pytest.importorskip("transformers")
    import torch

    from gcr.goals.testing import save_tiny_grounding_dino, save_tiny_sam

    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("hf_models")
    return save_tiny_grounding_dino(root / "gdino"), save_tiny_sam(root / "sam")


@pytest.fixture
def stub():
    from gcr.goals.testing import StubChatServer

    with StubChatServer() as server:
        yield server
