"""Offline stand-ins for the goal classifiers' models: tiny random Hugging Face folders and a local
chat-completions stub. Tests and ``benchmarks/goal_latency.py`` use them; so can a user checking a
set-up on a machine without the real weights or network (the answers mean nothing)."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

__all__ = ["StubChatServer", "save_tiny_grounding_dino", "save_tiny_sam"]

WORDS = [
    "[PAD]",
    "[UNK]",
    "[CLS]",
    "[SEP]",
    "[MASK]",
    ".",
    "a",
    "an",
    "plushie",
    "drawer",
    "kettle",
    "object",
    "cube",
    "red",
    "the",
]


def save_tiny_grounding_dino(folder: str | Path) -> Path:
    """A ~130k-parameter random Grounding DINO (Swin + BERT) with its processor and a 15-word tokenizer."""
    import transformers
    from transformers import (
        BertConfig,
        BertTokenizer,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SwinConfig,
    )

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    vocab = folder.parent / f"{folder.name}_vocab.txt"
    vocab.write_text("\n".join(WORDS) + "\n")
    # transformers 5 has PIL-only image processors (no torchvision needed); 4.x the classic ones.
    image_processor = getattr(transformers, "GroundingDinoImageProcessorPil", transformers.GroundingDinoImageProcessor)
    processor = GroundingDinoProcessor(
        image_processor=image_processor(size={"shortest_edge": 64, "longest_edge": 64}),
        tokenizer=BertTokenizer(str(vocab)),
    )
    swin = SwinConfig(
        image_size=64,
        patch_size=4,
        embed_dim=8,
        depths=[1, 1, 1, 1],
        num_heads=[1, 1, 1, 1],
        window_size=2,
        out_features=["stage2", "stage3", "stage4"],
    )
    bert = BertConfig(
        vocab_size=len(WORDS),
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=16,
        max_position_embeddings=32,
    )
    # d_model must be a multiple of 32 (GroupNorm(32)); two decoder layers (their box heads are tied).
    cfg = GroundingDinoConfig(
        backbone_config=swin,
        text_config=bert,
        d_model=32,
        encoder_layers=1,
        decoder_layers=2,
        encoder_ffn_dim=16,
        decoder_ffn_dim=16,
        encoder_attention_heads=2,
        decoder_attention_heads=2,
        num_queries=10,
        num_feature_levels=3,
        encoder_n_points=1,
        decoder_n_points=1,
        max_text_len=32,
    )
    GroundingDinoForObjectDetection(cfg).save_pretrained(str(folder))
    processor.save_pretrained(str(folder))
    return folder


def save_tiny_sam(folder: str | Path) -> Path:
    """A tiny random SAM (64-px input) with its processor."""
    import transformers
    from transformers import (
        SamConfig,
        SamMaskDecoderConfig,
        SamModel,
        SamProcessor,
        SamPromptEncoderConfig,
        SamVisionConfig,
    )

    folder = Path(folder)
    image_processor = getattr(transformers, "SamImageProcessorPil", transformers.SamImageProcessor)
    vision = SamVisionConfig(
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        mlp_dim=16,
        output_channels=16,
        image_size=64,
        patch_size=8,
        window_size=2,
        global_attn_indexes=[0],
        num_pos_feats=8,
    )
    prompt = SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=8, mask_input_channels=4)
    decoder = SamMaskDecoderConfig(
        hidden_size=16, num_hidden_layers=1, num_attention_heads=2, mlp_dim=16, iou_head_hidden_dim=16
    )
    SamModel(
        SamConfig(vision_config=vision, prompt_encoder_config=prompt, mask_decoder_config=decoder)
    ).save_pretrained(str(folder))
    SamProcessor(
        image_processor=image_processor(
            size={"longest_edge": 64},
            pad_size={"height": 64, "width": 64},
            mask_size={"longest_edge": 16},
            mask_pad_size={"height": 16, "width": 16},
        )
    ).save_pretrained(str(folder))
    return folder


#: Behaviour by the first path segment of the request (``{url}/yes/v1``): the reply's content.
STUB_ANSWERS = {"yes": "Yes.", "no": "  NO", "garbage": "maybe", "both": "yes and no", "slow": "yes"}


class _Handler(BaseHTTPRequestHandler):
    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))) or b"{}")
        mode = self.path.strip("/").split("/")[0]
        stub: StubChatServer = self.server.stub
        with stub.lock:
            stub.requests.append(
                {"t": time.monotonic(), "mode": mode, "body": body, "auth": self.headers.get("Authorization")}
            )
            n = sum(r["mode"] == mode for r in stub.requests)
        if mode == "slow":
            time.sleep(stub.slow_s)
        if mode == "500" or (mode == "flaky" and n % 2 == 1):
            return self._send(500, b"internal error")
        if mode == "notjson":
            return self._send(200, b"<html>oops</html>")
        reply = {"choices": [{"message": {"role": "assistant", "content": STUB_ANSWERS.get(mode, "yes")}}]}
        self._send(200, json.dumps(reply).encode())

    def _send(self, code: int, data: bytes) -> None:
        try:
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):  # the client gave up (a timeout)
            pass

    def log_message(self, *args):
        pass


class StubChatServer:
    """A local ``/…/chat/completions`` stand-in on a free port, in a thread; records every request.

    ``url(mode)`` is a base URL for the vlm plug-in: modes yes, no, garbage ("maybe"), both
    ("yes and no"), slow (answers after ``slow_s``), 500 (HTTP 500), flaky (500 then yes),
    notjson (HTTP 200 with HTML).
    """

    def __init__(self, slow_s: float = 0.6):
        self.slow_s = slow_s
        self.requests: list[dict] = []
        self.lock = threading.Lock()
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
        self.server.daemon_threads = True
        self.server.stub = self
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self.thread.start()

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}"

    def url(self, mode: str) -> str:
        return f"{self.base}/{mode}/v1"

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    def __enter__(self) -> StubChatServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
