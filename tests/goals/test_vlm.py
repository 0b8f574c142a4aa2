"""The VLM goal classifier against a local stub of an OpenAI-compatible chat completions server."""

import base64
import io
import json
import time

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.goals.base import describe, load_classifier
from gcr.goals.vlm import RateLimiter, VLMGoal, parse_yes_no


def make(stub, mode, **opts):
    return load_classifier(
        "vlm", "kettle", {"url": stub.url(mode), "max_calls_per_s": 0, "timeout_s": 2, "retry_backoff_s": 0.0, **opts}
    )


def steps(n, size=(24, 32)):
    rng = np.random.default_rng(0)
    return [
        {
            "images": {"front": rng.integers(0, 255, (*size, 3), dtype=np.uint8)},
            "proprio": None,
            "sim_success": None,
            "episode": 0,
            "t": t,
        }
        for t in range(n)
    ]


def test_parse_yes_no_is_strict():
    for text in ("Yes.", "yes", " YES! ", "**Yes**", '"yes"', [{"type": "text", "text": "Yes"}]):
        assert parse_yes_no(text) is True
    for text in ("No.", "no", "No!"):
        assert parse_yes_no(text) is False
    for text in ("maybe", "yes and no", "Yes, the kettle is on", "", None, 3, "I think yes", "nope"):
        assert parse_yes_no(text) is None
    assert parse_yes_no("No, it is not on the stove.", strict=False) is False
    assert parse_yes_no("Yes, but no lid", strict=False) is None


def test_yes_no_and_the_request_payload(stub):
    clf = make(stub, "yes", question="Is the kettle on the stove?", model="tiny-vlm")
    assert isinstance(clf, VLMGoal) and describe(clf)["cameras"] == ["front"]
    assert describe(clf)["options"]["model"] == "tiny-vlm"
    assert clf.classify(steps(2)) == [True, True]
    assert make(stub, "no").classify(steps(1)) == [False]
    req = stub.requests[0]["body"]
    assert req["model"] == "tiny-vlm"
    text, image = req["messages"][0]["content"]
    assert text == {"type": "text", "text": "Is the kettle on the stove?"}
    url = image["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    from PIL import Image

    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    assert decoded.shape == (24, 32, 3) and np.array_equal(decoded, steps(1)[0]["images"]["front"])
    assert clf.stats() == {**clf.stats(), "queries": 2, "positives": 2, "calls": 2, "unparsed": 0}


def test_non_answers_are_counted_and_false(stub):
    for mode in ("garbage", "both", "notjson"):
        clf = make(stub, mode)
        assert clf.classify(steps(2)) == [False, False]
        assert clf.stats()["unparsed"] == 2 and clf.stats()["calls"] == 2  # an answer is not retried
    # ... and is asked again when the actor re-sends the step, where a real answer is remembered.
    assert clf.classify(steps(2)) == [False, False] and clf.stats()["calls"] == 4 and clf.stats()["cached"] == 0


def test_a_resent_batch_is_answered_from_memory(stub):
    clf = make(stub, "yes")
    assert clf.classify(steps(3)) == [True] * 3
    assert clf.classify(steps(4)) == [True] * 4  # the actor's retry, with one more step
    assert clf.stats()["calls"] == 4 and clf.stats()["cached"] == 3 and len(stub.requests) == 4
    other = steps(1)
    other[0]["images"]["front"] = other[0]["images"]["front"][::-1].copy()  # same (episode, t), new image
    clf.classify(other)
    assert clf.stats()["calls"] == 5


def test_timeouts_and_server_errors_retry_then_count(stub):
    clf = make(stub, "slow", timeout_s=0.15, retries=1)
    t0 = time.monotonic()
    assert clf.classify(steps(2)) == [False, False]
    assert time.monotonic() - t0 < 2.0  # bounded: 2 steps x 2 tries x 0.15 s, plus overhead
    assert clf.stats()["timeouts"] == 2 and clf.stats()["calls"] == 4 and clf.stats()["retries"] == 2
    clf = make(stub, "500", retries=2)
    assert clf.classify(steps(1)) == [False]
    assert clf.stats()["http_errors"] == 1 and clf.stats()["calls"] == 3
    # A 500 followed by an answer: the retry gets it.
    clf = make(stub, "flaky", retries=1)
    assert clf.classify(steps(1)) == [True] and clf.stats()["retries"] == 1
    # Nobody listening: a connection error is a timeout, not an exception.
    dead = load_classifier(
        "vlm", "kettle", {"url": "http://127.0.0.1:9/v1", "retries": 0, "timeout_s": 0.5, "max_calls_per_s": 0}
    )
    assert dead.classify(steps(1)) == [False] and dead.stats()["timeouts"] == 1


def test_rate_bound(stub):
    clf = make(stub, "yes", max_calls_per_s=20)
    released, wait = [], clf.limiter.wait

    def recorded_wait():
        slept = wait()
        released.append(clf.limiter.last)
        return slept

    clf.limiter.wait = recorded_wait
    t0 = time.monotonic()
    assert clf.classify(steps(5)) == [True] * 5
    assert time.monotonic() - t0 >= 4 / 20 - 1e-9  # (1e-9: float rounding, not time)
    # The bound holds, exactly, between the times the limiter let the calls through. (A clock read in
    # the client or the server after that is late by however long a loaded machine delays its thread.)
    assert len(released) == 5 and len(stub.requests) == 5 and min(np.diff(released)) >= 1 / 20 - 1e-9
    limiter = RateLimiter(0)
    assert limiter.wait() == 0.0


def test_bad_queries_and_config(stub, monkeypatch):
    clf = make(stub, "yes", camera="side")
    assert clf.classify(steps(1) + [{"images": {"side": np.zeros((4, 4), np.uint8)}}]) == [False, False]
    assert clf.stats()["bad_input"] == 2 and not stub.requests
    with pytest.raises(GcrError, match="never put the API key"):
        load_classifier("vlm", "kettle", {"url": stub.base, "api_key": "sk-secret"})
    with pytest.raises(GcrError, match="GCR_TEST_KEY.*not set"):
        load_classifier("vlm", "kettle", {"url": stub.base, "api_key_env": "GCR_TEST_KEY"})
    with pytest.raises(GcrError, match="url="):
        load_classifier("vlm", "kettle", {})
    with pytest.raises(GcrError, match="timeout_s"):
        load_classifier("vlm", "kettle", {"url": stub.base, "timeout_s": 0})
    monkeypatch.setenv("GCR_TEST_KEY", "sk-test")
    keyed = make(stub, "yes", api_key_env="GCR_TEST_KEY")
    assert keyed.classify(steps(1)) == [True] and stub.requests[-1]["auth"] == "Bearer sk-test"
    assert "sk-test" not in json.dumps(describe(keyed))
