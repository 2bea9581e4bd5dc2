"""The examples in the docstrings of every module run and give what they say."""
import doctest
import importlib
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "lqh"
MODULES = sorted(".".join(p.relative_to(PKG.parent).with_suffix("").parts).removesuffix(".__init__")
                 for p in PKG.rglob("*.py") if p.name != "__main__.py")


def _source(name):
    p = PKG.parent / (name.replace(".", "/") + ".py")
    return p if p.exists() else PKG.parent / name.replace(".", "/") / "__init__.py"


WITH_EXAMPLES = [m for m in MODULES if ">>>" in _source(m).read_text()]


def test_the_modules_with_examples_are_found():
    assert {"lqh", "lqh.core.fields", "lqh.deform.deformer", "lqh.merge.merging"} <= set(WITH_EXAMPLES)


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples(name):
    mod = importlib.import_module(name)
    failed, attempted = doctest.testmod(mod, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert attempted > 0 and failed == 0
