"""A yes/no question about the camera image to a vision-language model: the paper's kettle check.

Any OpenAI-compatible ``/v1/chat/completions`` endpoint works (OpenAI, vLLM, llama.cpp server,
Ollama): the image travels as a base64 data URL in the message. The API key is read from the
environment variable the config names, so no key ever sits in a run config::

    export OPENAI_API_KEY=...
    gcr train ... --goal-classifier vlm --goal-option url=https://api.openai.com/v1 \\
        --goal-option model=gpt-4o --goal-option api_key_env=OPENAI_API_KEY \\
        --goal-option question="Is the kettle on the stove? Answer yes or no." \\
        --set actor.goal_timeout_s=120

Each call is bounded (``timeout_s`` per try, as requests' connect/read timeout, and ``retries``
more tries) and rate-limited (``max_calls_per_s``). An answer that is neither yes nor no, or a
call that keeps failing, is counted (``unparsed``; ``timeouts``, which include an unreachable
server; ``http_errors``) and labels the step "not reached"; classify never raises. The actor
asks about up to 64 steps per request and re-sends them after ``actor.goal_timeout_s``; answers
are remembered per step, so the re-sent steps are not asked again, but a timeout above
64 × the VLM's latency saves the re-sends.
"""

from __future__ import annotations

import base64
import io
import os
import re
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcr.errors import GcrError
from gcr.goals.common import PluginBase, options_to_config

__all__ = ["RateLimiter", "VLMConfig", "VLMGoal", "encode_image", "parse_yes_no"]


@dataclass
class VLMConfig:
    #: Server base (``http://host:8000/v1``) or the full ``.../chat/completions`` URL.
    url: str | None = None
    model: str = "gpt-4o"
    question: str = "Has the task in this image been completed? Answer with one word: yes or no."
    #: Name of the environment variable holding the API key (None: no Authorization header).
    api_key_env: str | None = None
    camera: str = "front"
    #: Seconds per try (connect and read); a try that takes longer counts as a timeout.
    timeout_s: float = 30.0
    #: Extra tries after a timeout, a connection error, HTTP 429 or 5xx.
    retries: int = 2
    #: Wait before retry k (0-based): retry_backoff_s * 2**k.
    retry_backoff_s: float = 1.0
    #: Upper bound on requests per second, retries included (0: no bound).
    max_calls_per_s: float = 1.0
    image_format: str = "png"
    #: OpenAI image detail: low (fewer tokens, faster) or high or auto.
    detail: str = "low"
    max_tokens: int = 5
    temperature: float = 0.0
    #: True: the answer must be the single word yes or no (case, spaces, quotes, punctuation aside).
    #: False: a leading yes/no decides if the other word does not appear ("No, it is closed.").
    strict: bool = True


_WORDS = re.compile(r"[a-z]+")


def parse_yes_no(text: Any, strict: bool = True) -> bool | None:
    """True for yes, False for no, None for anything else ("maybe", "yes and no", "")."""
    if isinstance(text, list):  # content as a list of parts
        text = " ".join(p.get("text", "") for p in text if isinstance(p, dict))
    if not isinstance(text, str):
        return None
    words = _WORDS.findall(text.lower())
    if not words or words[0] not in ("yes", "no"):
        return None
    if strict:
        return (words[0] == "yes") if len(words) == 1 else None
    other = "no" if words[0] == "yes" else "yes"
    return None if other in words[1:] else words[0] == "yes"


def encode_image(image: np.ndarray, fmt: str = "png") -> str:
    """An RGB uint8 image as a ``data:image/...;base64,`` URL."""
    from PIL import Image

    buf = io.BytesIO()
    pil_fmt = {"png": "PNG", "jpeg": "JPEG", "jpg": "JPEG"}[fmt]
    Image.fromarray(image).save(buf, format=pil_fmt, **({"quality": 90} if pil_fmt == "JPEG" else {}))
    mime = "png" if pil_fmt == "PNG" else "jpeg"
    return f"data:image/{mime};base64,{base64.b64encode(buf.getvalue()).decode('ascii')}"


class RateLimiter:
    """Spaces calls at least 1 / rate seconds apart (thread-safe); rate 0 never waits.

    The next slot counts from when a call actually went out, so a late wake-up never lets two
    calls through closer together than the bound (no catching up).
    """

    def __init__(self, rate: float):
        self.interval = 1.0 / rate if rate > 0 else 0.0
        self._last = -float("inf")
        self._lock = threading.Lock()

    def wait(self) -> float:
        """Sleep until the next call is allowed; returns the seconds slept."""
        if not self.interval:
            return 0.0
        with self._lock:  # callers queue here: each waits for the previous call's slot
            start = now = time.monotonic()
            while now < self._last + self.interval:
                time.sleep(self._last + self.interval - now)
                now = time.monotonic()
            self._last = now
        return now - start

    @property
    def last(self) -> float:
        """When the last call was let through (``time.monotonic()``)."""
        return self._last


class VLMGoal(PluginBase):
    """One chat-completions request per step; see the module docstring."""

    name = "vlm"
    extra_counters = ("calls", "unparsed", "timeouts", "http_errors", "retries")
    cache_size = 4096

    def setup(self, task: str, **options: Any) -> None:
        if "api_key" in options:
            raise GcrError(
                "vlm goal classifier: never put the API key in the config; export it in an environment "
                "variable and pass its name, e.g. --goal-option api_key_env=OPENAI_API_KEY"
            )
        cfg = options_to_config(VLMConfig, options, self.name)
        if not cfg.url:
            raise GcrError(
                "the vlm goal classifier needs --goal-option url=http://HOST:PORT/v1 "
                "(an OpenAI-compatible chat completions server)"
            )
        if not re.match(r"https?://", cfg.url):
            raise GcrError(f"vlm option url={cfg.url!r} must start with http:// or https://")
        url = cfg.url.rstrip("/")
        self.endpoint = url if url.endswith("/chat/completions") else url + "/chat/completions"
        if cfg.image_format not in ("png", "jpeg", "jpg"):
            raise GcrError(f"vlm option image_format={cfg.image_format!r}: use png or jpeg")
        if not cfg.timeout_s > 0 or cfg.retries < 0 or cfg.max_calls_per_s < 0 or cfg.retry_backoff_s < 0:
            raise GcrError(
                f"vlm options need timeout_s > 0, retries >= 0, max_calls_per_s >= 0 and "
                f"retry_backoff_s >= 0; got {cfg.timeout_s}, {cfg.retries}, {cfg.max_calls_per_s}, "
                f"{cfg.retry_backoff_s}"
            )
        if not cfg.question.strip():
            raise GcrError("vlm option question is empty; ask a yes/no question about the goal")
        self.headers = {"Content-Type": "application/json"}
        if cfg.api_key_env:
            key = os.environ.get(cfg.api_key_env)
            if not key:
                raise GcrError(
                    f"vlm option api_key_env={cfg.api_key_env}: that environment variable is not set "
                    "(or empty) in the goal classifier's environment; export it before `gcr train`"
                )
            self.headers["Authorization"] = f"Bearer {key}"
        try:
            import requests
        except ImportError:
            raise GcrError("the vlm goal classifier needs requests; install it with pip install 'gcr[vlm]'") from None

        self.requests = requests
        self.session = requests.Session()
        self.limiter = RateLimiter(cfg.max_calls_per_s)
        self.cameras = (cfg.camera,)
        self.cfg, self.task = cfg, task

    def payload(self, image: np.ndarray) -> dict:
        cfg = self.cfg
        return {
            "model": cfg.model,
            "max_tokens": cfg.max_tokens,
            "temperature": cfg.temperature,
            "messages": [
                {
                    "role": "user",
                    "content": [
                        {"type": "text", "text": cfg.question},
                        {
                            "type": "image_url",
                            "image_url": {"url": encode_image(image, cfg.image_format), "detail": cfg.detail},
                        },
                    ],
                }
            ],
        }

    def ask(self, image: np.ndarray) -> bool | None:
        """The model's answer for one image; None when it gave none (counted) after the tries allowed."""
        cfg, body = self.cfg, self.payload(image)
        timed_out = False
        for attempt in range(cfg.retries + 1):
            if attempt:
                self.count("retries")
                time.sleep(cfg.retry_backoff_s * 2 ** (attempt - 1))
            self.limiter.wait()
            self.count("calls")
            try:
                r = self.session.post(self.endpoint, json=body, headers=self.headers, timeout=cfg.timeout_s)
            except self.requests.Timeout as e:
                timed_out, why = True, f"no answer within {cfg.timeout_s} s ({type(e).__name__})"
                continue
            except self.requests.RequestException as e:
                timed_out, why = True, f"cannot reach {self.endpoint} ({type(e).__name__}: {e})"
                continue
            timed_out = False
            if r.status_code == 429 or r.status_code >= 500:
                why = f"HTTP {r.status_code}"
                continue
            if r.status_code != 200:  # a bad request or key: retrying will not help
                self.count("http_errors")
                self._warn(
                    "vlm goal classifier: %s answered HTTP %d: %s (http_errors %d)",
                    self.endpoint,
                    r.status_code,
                    r.text[:200],
                    self.counters["http_errors"],
                )
                return None
            try:
                text = r.json()["choices"][0]["message"]["content"]
            except (ValueError, KeyError, IndexError, TypeError):
                text = None
            answer = parse_yes_no(text, cfg.strict)
            if answer is None:
                self.count("unparsed")
                self._warn(
                    "vlm goal classifier: answer %r is neither yes nor no; labelled as not reached (unparsed %d)",
                    (text if text is not None else r.text)[:200],
                    self.counters["unparsed"],
                )
            return answer
        self.count("timeouts" if timed_out else "http_errors")
        self._warn(
            "vlm goal classifier: %s after %d tries; labelled as not reached (timeouts %d, http_errors %d)",
            why,
            cfg.retries + 1,
            self.counters["timeouts"],
            self.counters["http_errors"],
        )
        return None

    def classify(self, steps) -> list[bool]:
        labels = []
        for s in steps:
            image = self.frame(s, self.cfg.camera)
            answer = None
            if image is not None:
                key = self.answer_key(s, image)
                answer = self.recall(key)
                if answer is None:
                    try:
                        answer = self.ask(image)
                    except Exception as e:  # noqa: BLE001 - a step's failure must not stop the role
                        self.failed("the VLM query", e)
                    if answer is not None:  # a non-answer is asked again if the step comes back
                        self.remember(key, answer)
            labels.append(bool(answer))
        return self.finish(labels, steps)
