"""sphsim/errors.py: every error the user sees is one line."""

import pytest

from sphsim.errors import InputError, OutputError, SceneError, SphsimError, UnstableError


@pytest.mark.parametrize("cls", [SphsimError, InputError, SceneError, UnstableError, OutputError])
def test_a_library_message_with_line_breaks_becomes_one_line(cls):
    # HDF5's full-disk message, as h5py gives it: a line break inside the parentheses
    lib = ("Unable to flush dataset (file write failed: time = Mon Dec 21 17:59:06 2026\n"
           ", filename = 'o.h5', errno = 28)\r\nmore\u2028and\x85last")
    e = cls(f"writing o.h5 failed ({lib})")
    text = str(e)
    assert len(text.splitlines()) == 1, text
    assert "2026 , filename = 'o.h5', errno = 28) more and last" in text  # nothing dropped
    assert e.exit_code == cls.exit_code
