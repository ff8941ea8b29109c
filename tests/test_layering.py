"""The package's layering: ``common/`` depends on no room above it, and ``import sb3_branching`` stays light.

Each check runs in a fresh interpreter, so modules imported by other tests cannot hide a dependency.
"""

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import sb3_branching.common

PACKAGE_DIR = Path(sb3_branching.common.__file__).parent.parent
COMMON_MODULES = sorted(
    info.name
    for info in pkgutil.walk_packages(sb3_branching.common.__path__, prefix="sb3_branching.common.")
    if not info.name.rsplit(".", 1)[-1].startswith("_")
)
#: rooms above ``common`` (data flows env -> wrapper -> policy -> algorithm -> report)
UPPER_ROOMS = (
    "sb3_branching.envs",
    "sb3_branching.bppo",
    "sb3_branching.bdq",
    "sb3_branching.report",
    "sb3_branching.callbacks",
    "sb3_branching.cli",
    "sb3_branching.zoo",
)


def _modules_after(code: str) -> list[str]:
    """Names in ``sys.modules`` after running ``code`` in a fresh interpreter."""
    script = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _import_without_package_init(module: str) -> str:
    """Code that imports ``module`` without running ``sb3_branching/__init__.py`` (which registers the env ids and
    therefore imports ``sb3_branching.envs``): the package is put in ``sys.modules`` as a bare namespace first."""
    return (
        "import importlib, sys, types\n"
        "pkg = types.ModuleType('sb3_branching')\n"
        f"pkg.__path__ = [{str(PACKAGE_DIR)!r}]\n"
        "sys.modules['sb3_branching'] = pkg\n"
        f"importlib.import_module({module!r})\n"
    )


def test_common_modules_are_found():
    assert "sb3_branching.common.spaces" in COMMON_MODULES and "sb3_branching.common.wrappers" in COMMON_MODULES
    assert len(COMMON_MODULES) >= 8


@pytest.mark.parametrize("module", COMMON_MODULES)
def test_common_module_imports_no_upper_room(module):
    loaded = _modules_after(_import_without_package_init(module))
    assert module in loaded
    upper = [name for name in loaded if name.startswith(UPPER_ROOMS)]
    assert upper == [], f"{module} imports {upper}"
    assert not [name for name in loaded if name.split(".")[0] in ("minerl", "vizdoom", "ray", "matplotlib")]


def test_import_package_loads_no_optional_library():
    loaded = _modules_after("import sb3_branching")
    heavy = sorted({name.split(".")[0] for name in loaded} & {"minerl", "vizdoom", "numba", "ray", "matplotlib", "av"})
    assert heavy == []
    assert "sb3_branching.envs" in loaded  # the gymnasium ids are registered


def test_import_package_registers_env_ids():
    out = subprocess.run(
        [sys.executable, "-c", "import gymnasium, sb3_branching; print(sorted(gymnasium.registry))"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout
    for env_id in ("sb3_branching/HybridTarget-v0", "sb3_branching/DoomNavigateDense-v0", "sb3_branching/MineRLTreechop-v0"):
        assert env_id in out
