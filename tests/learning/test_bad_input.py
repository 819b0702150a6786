"""Learning files from elsewhere are refused safely, without advice to load them unsafely."""

import numpy as np
import pytest

from cellbot.errors import DataError
from cellbot.learning.dataset import Dataset


def test_a_pickled_file_is_refused_without_suggesting_unsafe_loading(tmp_path):
    path = tmp_path / "evil.npy"
    np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DataError, match="pickled objects, which cellbot never loads") as info:
        Dataset.load(path)
    assert "allow_pickle" not in str(info.value)
