"""groups.unique_ints against np.unique: values, inverse, counts and their dtypes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ccmma_cli.groups import unique_ints


def _same(a, b):
    a = a if isinstance(a, tuple) else (a,)
    b = b if isinstance(b, tuple) else (b,)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
        assert x.dtype == y.dtype


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([np.int64, np.int32, np.int16, np.int8, np.uint8, np.uint16, np.uint64]).flatmap(
           lambda dt: st.tuples(st.just(dt), st.lists(st.integers(int(np.iinfo(dt).min), int(np.iinfo(dt).max))
                                                      | st.integers(-5, 40).filter(lambda x: x >= np.iinfo(dt).min),
                                                      min_size=1, max_size=300))),
       st.booleans(), st.booleans())
def test_agrees_with_np_unique(typed, inverse, counts):
    dtype, values = typed
    v = np.array(values, dtype=dtype)
    _same(unique_ints(v, return_inverse=inverse, return_counts=counts),
          np.unique(v, return_inverse=inverse, return_counts=counts))


@pytest.mark.parametrize("v", [np.zeros(0, np.int64), np.array([0, 2**40, -2**40]), np.array([1.5, 1.5, 0.0]),
                               np.array([True, False, True]), np.array([-128, 127, 0], dtype=np.int8),
                               np.array([-20000, 20000, 5], dtype=np.int16), np.array([7, 7, 7], dtype=np.int16),
                               np.array([2**64 - 1, 2**64 - 3, 2**64 - 1], dtype=np.uint64)])
def test_empty_wide_extreme_and_non_integer_arrays(v):
    _same(unique_ints(v, return_inverse=True, return_counts=True),
          np.unique(v, return_inverse=True, return_counts=True))
