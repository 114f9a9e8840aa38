"""The text-embedding cache (on the real sentence encoder) and the registries."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from topofield.errors import InputError, UnknownNameError
from topofield.perception import (
    AppearanceEncoder,
    CachedTextEncoder,
    CacheInfo,
    SbertTextEncoder,
    TextEncoder,
    detector_names,
    get_detector,
    get_image_encoder,
    get_text_encoder,
    image_encoder_names,
    register_image_encoder,
    text_encoder_names,
)
from topofield.perception.registry import Registry


def test_hits_and_misses(sbert: SbertTextEncoder) -> None:
    cached = CachedTextEncoder(sbert)
    assert isinstance(cached, TextEncoder)
    assert cached.name == sbert.name and cached.dim == sbert.dim
    texts = ["sink in the kitchen", "bed in the bedroom", "sink in the kitchen"]
    first = cached.encode_texts(texts)
    assert cached.cache_info() == CacheInfo(hits=1, misses=2, maxsize=10_000, currsize=2)
    np.testing.assert_allclose(first, sbert.encode_texts(texts), atol=1e-6)
    again = cached.encode_texts(["bed in the bedroom", "sofa in the living room"])
    assert cached.cache_info() == CacheInfo(hits=2, misses=3, maxsize=10_000, currsize=3)
    np.testing.assert_array_equal(again[0], first[1])
    assert cached.encode_texts([]).shape == (0, sbert.dim)
    with pytest.raises(InputError, match=r"texts\[1\] is empty"):
        cached.encode_texts(["ok", " "])


def test_results_are_copies(sbert: SbertTextEncoder) -> None:
    cached = CachedTextEncoder(sbert)
    a = cached.encode_texts(["lamp"])
    a[:] = 0.0
    assert np.linalg.norm(cached.encode_texts(["lamp"])) == pytest.approx(1.0, abs=1e-5)


def test_lru_eviction(sbert: SbertTextEncoder) -> None:
    cached = CachedTextEncoder(sbert, max_entries=2)
    cached.encode_texts(["a chair"])
    cached.encode_texts(["a table"])
    cached.encode_texts(["a chair"])  # now "a table" is the least recently used
    cached.encode_texts(["a door"])  # evicts "a table"
    assert cached.cache_info().currsize == 2
    before = cached.cache_info().misses
    cached.encode_texts(["a chair", "a door"])
    assert cached.cache_info().misses == before
    cached.encode_texts(["a table"])
    assert cached.cache_info().misses == before + 1
    cached.cache_clear()
    assert cached.cache_info() == CacheInfo(0, 0, 2, 0)
    with pytest.raises(InputError, match="max_entries must be >= 1"):
        CachedTextEncoder(sbert, max_entries=0)


def test_thread_safe(sbert: SbertTextEncoder) -> None:
    cached = CachedTextEncoder(sbert, max_entries=8)  # small: eviction races too
    vocab = [f"object {i} in room {i % 3}" for i in range(12)]
    reference = sbert.encode_texts(vocab)
    errors: list[BaseException] = []

    def worker(seed: int) -> None:
        rng = np.random.default_rng(seed)
        try:
            for _ in range(15):
                idx = rng.integers(0, len(vocab), 5)
                got = cached.encode_texts([vocab[i] for i in idx])
                np.testing.assert_allclose(got, reference[idx], atol=1e-5)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(s,)) for s in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[0]
    info = cached.cache_info()
    assert info.hits + info.misses == 6 * 15 * 5 and info.currsize <= 8


def test_get_text_encoder_caches_by_default(sbert: SbertTextEncoder) -> None:
    enc = get_text_encoder()
    assert isinstance(enc, CachedTextEncoder) and enc.name == sbert.name
    plain = get_text_encoder("sbert", cache=False)
    assert isinstance(plain, SbertTextEncoder)
    assert plain._model is sbert._model  # one model per directory and device


def test_unknown_names_list_the_known_ones() -> None:
    with pytest.raises(UnknownNameError, match=r"unknown text encoder 'bert'; known: clip, sbert"):
        get_text_encoder("bert")
    with pytest.raises(UnknownNameError, match=r"known: appearance, clip"):
        get_image_encoder("dino")
    with pytest.raises(UnknownNameError, match=r"unknown detector 'yolo'; known: annotations"):
        get_detector("yolo")
    assert str(UnknownNameError("plain message")) == "plain message"
    assert {"sbert", "clip"} <= set(text_encoder_names())
    assert {"appearance", "clip"} <= set(image_encoder_names())
    assert "annotations" in detector_names()


def test_register_and_replace() -> None:
    reg: Registry[object] = Registry("widget")
    reg.register("a", lambda **kw: ("a", kw))
    assert reg.create("a", x=1) == ("a", {"x": 1})
    with pytest.raises(ValueError, match="already registered"):
        reg.register("a", lambda **kw: None)
    reg.register("a", lambda **kw: "replaced", replace=True)
    assert reg.create("a") == "replaced"
    with pytest.raises(ValueError, match="widget name must be non-empty"):
        reg.register(" b", lambda **kw: None)
    with pytest.raises(UnknownNameError, match="known: a"):
        reg.create("b")

    register_image_encoder("test-appearance", lambda **kw: AppearanceEncoder(**kw), replace=True)
    assert isinstance(get_image_encoder("test-appearance"), AppearanceEncoder)
