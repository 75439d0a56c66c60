"""Lazy package fronts: names load on first use, the front itself imports nothing heavy."""

from __future__ import annotations

import json
import subprocess
import sys
import types

import pytest

from omnifit_data.lazy import lazy_front


def test_lazy_front_loads_caches_and_refuses(monkeypatch):
    pkg = types.ModuleType("fake_pkg")
    pkg.__path__ = []
    sub = types.ModuleType("fake_pkg.sub")
    sub.VALUE = 42
    monkeypatch.setitem(sys.modules, "fake_pkg", pkg)
    monkeypatch.setitem(sys.modules, "fake_pkg.sub", sub)
    getattr_, dir_ = lazy_front("fake_pkg", {"VALUE": "sub", "MISSING": "sub"})
    pkg.__getattr__ = getattr_
    assert "VALUE" not in vars(pkg) and "VALUE" in dir_()
    assert pkg.VALUE == 42 and vars(pkg)["VALUE"] == 42  # cached: later lookups are plain attributes
    with pytest.raises(AttributeError, match=r"module 'fake_pkg' has no attribute 'nope'"):
        pkg.nope  # noqa: B018
    with pytest.raises(AttributeError, match="MISSING"):  # listed but not defined: the submodule's own error
        pkg.MISSING  # noqa: B018


@pytest.mark.parametrize("package, name", [("omnifit_data.body", "BodyModel"), ("omnifit_model.fitting", "fit_to_landmarks")])
def test_package_fronts_are_lazy(package, name):
    code = f"""import json, sys
import {package} as p
before = "torch" in sys.modules
listed = set(p.__all__) <= set(dir(p))
obj = getattr(p, {name!r})
print(json.dumps({{"torch_before": before, "listed": listed, "module": obj.__module__, "after": "torch" in sys.modules}}))
"""
    out = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    assert out == {"torch_before": False, "listed": True, "module": out["module"], "after": True}
    assert out["module"].startswith(package + ".")
