"""Named random streams: independent of the order, number and process of the draws."""

import multiprocessing as mp

import numpy as np
import pytest

from ksztri_infer.seeding import stream


def _draw(args):
    seed, names = args
    return stream(seed, *names).standard_normal(4)


def test_stream_same_names_same_numbers_in_any_order_and_process():
    keys = [("sim", i, "noise", ch) for i in range(3) for ch in ("f090", "f150")]
    serial = {k: _draw((7, k)) for k in keys}
    shuffled = {k: _draw((7, k)) for k in reversed(keys)}
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        par = dict(zip(keys, pool.map(_draw, [(7, k) for k in keys])))
    for k in keys:
        np.testing.assert_array_equal(serial[k], shuffled[k])
        np.testing.assert_array_equal(serial[k], par[k])


def test_stream_independent_of_channel_count():
    # adding a channel does not change another channel's draw (SeedSequence.spawn would)
    a = stream(3, "inpaint", "f150").standard_normal(5)
    b = stream(3, "inpaint", "f150").standard_normal(5)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(stream(3, "inpaint", "f090").standard_normal(5), a)
    assert not np.allclose(stream(4, "inpaint", "f150").standard_normal(5), a)


def test_stream_rejects_bad_seed_and_keys():
    with pytest.raises(ValueError, match="seed"):
        stream(-1, "x")
    with pytest.raises(ValueError, match="seed"):
        stream(True, "x")
    with pytest.raises(ValueError, match="stream key"):
        stream(1, -3)
