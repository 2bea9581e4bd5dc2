"""The examples in the docstrings run and give what they say."""
import doctest
import importlib

import pytest


@pytest.mark.parametrize("name", ["lqh", "lqh.core.fields", "lqh.deform.deformer"])
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    failed, attempted = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0
