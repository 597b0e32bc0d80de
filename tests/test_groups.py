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


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-5, 40), min_size=1, max_size=300),
       st.sampled_from([np.int64, np.int32, np.uint8, np.int16]), st.booleans(), st.booleans())
def test_agrees_with_np_unique(values, dtype, inverse, counts):
    v = np.array([x for x in values if np.iinfo(dtype).min <= x <= np.iinfo(dtype).max] or [0], dtype=dtype)
    _same(unique_ints(v, return_inverse=inverse, return_counts=counts),
          np.unique(v, return_inverse=inverse, return_counts=counts))


@pytest.mark.parametrize("v", [np.zeros(0, np.int64), np.array([0, 2**40, -2**40]), np.array([1.5, 1.5, 0.0]),
                               np.array([True, False, True])])
def test_empty_wide_and_non_integer_arrays_take_np_unique(v):
    _same(unique_ints(v, return_inverse=True, return_counts=True),
          np.unique(v, return_inverse=True, return_counts=True))
