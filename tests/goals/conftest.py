"""Tiny randomly initialised Grounding DINO and SAM folders, saved as a user's downloads would be."""

from __future__ import annotations

import pytest

WORDS = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "an", "plushie", "drawer", "kettle", "object",
         "cube", "red", "the"]


def save_tiny_grounding_dino(folder) -> None:
    import transformers
    from transformers import (BertConfig, BertTokenizer, GroundingDinoConfig, GroundingDinoForObjectDetection,
                              GroundingDinoProcessor, SwinConfig)

    # transformers 5 has PIL-only image processors (no torchvision needed); 4.x the classic ones.
    image_processor = getattr(transformers, "GroundingDinoImageProcessorPil", transformers.GroundingDinoImageProcessor)

    folder.mkdir(parents=True, exist_ok=True)
    vocab = folder.parent / f"{folder.name}_vocab.txt"
    vocab.write_text("\n".join(WORDS) + "\n")
    processor = GroundingDinoProcessor(
        image_processor=image_processor(size={"shortest_edge": 64, "longest_edge": 64}),
        tokenizer=BertTokenizer(str(vocab)))
    swin = SwinConfig(image_size=64, patch_size=4, embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1],
                      window_size=2, out_features=["stage2", "stage3", "stage4"])
    bert = BertConfig(vocab_size=len(WORDS), hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=16, max_position_embeddings=32)
    # d_model must be a multiple of 32 (GroupNorm(32)); two decoder layers (their box heads are tied).
    cfg = GroundingDinoConfig(backbone_config=swin, text_config=bert, d_model=32, encoder_layers=1, decoder_layers=2,
                              encoder_ffn_dim=16, decoder_ffn_dim=16, encoder_attention_heads=2,
                              decoder_attention_heads=2, num_queries=10, num_feature_levels=3, encoder_n_points=1,
                              decoder_n_points=1, max_text_len=32)
    GroundingDinoForObjectDetection(cfg).save_pretrained(str(folder))
    processor.save_pretrained(str(folder))


def save_tiny_sam(folder) -> None:
    import transformers
    from transformers import (SamConfig, SamMaskDecoderConfig, SamModel, SamProcessor, SamPromptEncoderConfig,
                              SamVisionConfig)

    image_processor = getattr(transformers, "SamImageProcessorPil", transformers.SamImageProcessor)

    vision = SamVisionConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, mlp_dim=16,
                             output_channels=16, image_size=64, patch_size=8, window_size=2, global_attn_indexes=[0],
                             num_pos_feats=8)
    prompt = SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=8, mask_input_channels=4)
    decoder = SamMaskDecoderConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, mlp_dim=16,
                                   iou_head_hidden_dim=16)
    SamModel(SamConfig(vision_config=vision, prompt_encoder_config=prompt, mask_decoder_config=decoder)).save_pretrained(
        str(folder))
    SamProcessor(image_processor=image_processor(
        size={"longest_edge": 64}, pad_size={"height": 64, "width": 64}, mask_size={"longest_edge": 16},
        mask_pad_size={"height": 16, "width": 16})).save_pretrained(str(folder))


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory):
    """(grounding_dino_dir, sam_dir) of tiny random models; built once per test session."""
    pytest.importorskip("transformers")
    import torch

    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("hf_models")
    save_tiny_grounding_dino(root / "gdino")
    save_tiny_sam(root / "sam")
    return root / "gdino", root / "sam"
