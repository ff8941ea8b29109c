"""
Runs the tests marked ``ray`` (they start Ray clusters) inside a private network namespace, where only loopback is
up: on the build machines Ray binds to the machine's network address unless loopback is all there is.

The default suite (``pytest -m "not slow" tests``) runs ``pytest -m "ray and not slow"`` on the Ray test modules in
``unshare -n`` (as root; ``unshare -r -n`` otherwise, where user namespaces are allowed) and passes when they do;
``-m slow`` runs their slow ones. Where no namespace can be made the test is skipped, saying so.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile

import pytest
from ray_helpers import IN_PRIVATE_NETWORK, REPO

RAY_TEST_MODULES = ["tests/test_ray_vec_env.py", "tests/test_ray_faults.py", "tests/test_vec_env_semantics.py"]


def _unshare_prefix() -> list[str] | None:
    """The command prefix that enters a new network namespace, or ``None`` where none can be made."""
    unshare, ip = shutil.which("unshare"), shutil.which("ip")
    if unshare is None or ip is None:
        return None
    prefix = [unshare, "-n"] if os.geteuid() == 0 else [unshare, "-r", "-n"]
    probe = subprocess.run([*prefix, ip, "link", "set", "lo", "up"], capture_output=True, timeout=30)
    return prefix if probe.returncode == 0 else None


@pytest.mark.parametrize("markers", ["ray and not slow", pytest.param("ray and slow", marks=pytest.mark.slow)])
def test_ray_tests_pass_in_a_private_network_namespace(markers):
    if IN_PRIVATE_NETWORK:
        pytest.skip("already inside a private network namespace: the Ray tests run directly here")
    prefix = _unshare_prefix()
    if prefix is None:
        pytest.skip(
            "the Ray tests need a private network namespace (unshare -n as root, or unshare -r -n) and `ip`: run "
            f"`unshare -n sh -c 'ip link set lo up && pytest -m ray {' '.join(RAY_TEST_MODULES)}'` as root"
        )
    env = {key: value for key, value in os.environ.items() if not key.startswith(("PYTEST_", "RAY_"))}
    env["OMP_NUM_THREADS"] = "1"
    with tempfile.TemporaryDirectory(prefix="ray-tests-", dir="/tmp") as tmp:
        env["RAY_TMPDIR"] = tmp  # the Ray clusters' files (their address file included) stay private
        command = [*prefix, "sh", "-c", 'ip link set lo up && exec "$0" "$@"', sys.executable, "-m", "pytest", "-q",
                   "-rfEs", "-p", "no:cacheprovider", "-m", markers, *RAY_TEST_MODULES]  # fmt: skip
        out = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=1200)
    report = out.stdout[-6000:] + out.stderr[-3000:]
    print(report)
    if out.returncode == 5:  # pytest: no test selected
        pytest.skip(f"no Ray tests marked {markers!r}")
    assert out.returncode == 0, report
    summary = out.stdout.strip().splitlines()[-1]
    assert re.search(r"\b\d+ passed\b", summary), summary
    assert "skipped" not in summary, summary  # inside the namespace nothing may be skipped
