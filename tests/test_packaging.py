"""The package as installed: its hyperparameter files are package data and ``train``'s default wherever it runs
(``-conf`` overrides them), every run-time data file is declared for the sdist and the wheel, and the version is one
number (``version.txt``, ``__version__``, the wheel's metadata, the changelog)."""

from __future__ import annotations

import configparser
import fnmatch
import os
import re
import shlex
import subprocess
import sys
import tarfile
import zipfile

import pytest
import yaml

import sb3_branching
from sb3_branching.zoo import cli, registry

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.dirname(os.path.abspath(sb3_branching.__file__))
ALGOS = ("bppo", "bdq", "ppo", "a2c")
TOY = "sb3_branching/HybridTarget-v0"
RUN = "logs/bppo/sb3_branching-HybridTarget-v0_1"


def _package_data_patterns() -> list[str]:
    config = configparser.ConfigParser()
    config.read(os.path.join(ROOT, "setup.cfg"))
    return [p.strip() for p in config["options.package_data"]["sb3_branching"].replace("\n", ",").split(",") if p.strip()]


def _data_files() -> list[str]:
    """Every file of the package that is not Python source, relative to the package (caches left out)."""
    out = []
    for folder, dirs, files in os.walk(PACKAGE):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        out += [os.path.relpath(os.path.join(folder, f), PACKAGE) for f in files if not f.endswith((".py", ".pyc"))]
    return sorted(out)


def _train_error(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["train", "--algo", "bppo", "--env", TOY, "--verbose", "0", *args])
    assert exit_info.value.code == 2
    assert not os.path.exists("logs"), "nothing may be created before the error"
    return capsys.readouterr().err.strip()


# --- the default hyperparameter files -------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ALGOS)
def test_default_file_is_the_packaged_one_from_an_empty_directory(algo, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = registry.default_hyperparams_file(algo)
    assert path == os.path.join(PACKAGE, "hyperparams", f"{algo}.yml") == os.path.join(registry.HYPERPARAMS_DIR, f"{algo}.yml")
    with open(path) as fh:
        assert TOY in yaml.safe_load(fh)


def test_a_hyperparams_folder_in_the_working_directory_does_not_shadow_the_packaged_file(tmp_path, monkeypatch) -> None:
    (tmp_path / "hyperparams").mkdir()
    (tmp_path / "hyperparams" / "bppo.yml").write_text(f"{TOY}:\n  n_timesteps: 1\n  bogus_key: 1\n")
    monkeypatch.chdir(tmp_path)
    assert registry.default_hyperparams_file("bppo") == os.path.join(PACKAGE, "hyperparams", "bppo.yml")


def test_an_algorithm_without_packaged_file_gets_the_zoo_default() -> None:
    assert registry.default_hyperparams_file("dqn") is None  # rl-zoo3's own dqn.yml is used then
    assert sorted(os.listdir(registry.HYPERPARAMS_DIR)) == sorted(f"{algo}.yml" for algo in ALGOS)


def test_train_checks_the_packaged_file_and_conf_replaces_it(tmp_path, monkeypatch, capsys) -> None:
    """The CLI's own parse path: without ``-conf`` the packaged entry is checked, with ``-conf`` only the given file."""
    monkeypatch.chdir(tmp_path)
    message = _train_error(["--variant", "nope"], capsys)
    assert f"{os.path.join(PACKAGE, 'hyperparams', 'bppo.yml')} has no hyperparameter entry '{TOY}:nope'" in message
    conf = tmp_path / "mine.yml"
    conf.write_text(f"{TOY}:\n  n_timesteps: 64\n  policy: MlpPolicy\n  bogus_key: 1\n")
    message = _train_error(["-conf", str(conf)], capsys)
    assert f"{conf} entry '{TOY}'" in message and "bogus_key" in message
    conf.write_text("sb3_branching/DoomNavigateDense-v0:\n  n_timesteps: 64\n")
    message = _train_error(["-conf", str(conf)], capsys)
    assert f"{conf} has no hyperparameter entry '{TOY}'" in message


def test_train_from_an_empty_directory_uses_the_packaged_file_and_conf_overrides_it(tmp_path, monkeypatch) -> None:
    """Two short runs: rl-zoo3's saved arguments and config name the file each one was trained with."""
    monkeypatch.chdir(tmp_path)
    flags = ["--algo", "bppo", "--env", TOY, "-n", "64", "--eval-freq", "-1", "-f", "logs", "--verbose", "0"]
    cli.main(["train", *flags, "-params", "n_steps:32", "batch_size:32", "n_epochs:1"])
    with open(f"{RUN}/sb3_branching-HybridTarget-v0/args.yml") as fh:
        assert yaml.unsafe_load(fh)["conf_file"] == os.path.join(PACKAGE, "hyperparams", "bppo.yml")
    with open(os.path.join(PACKAGE, "hyperparams", "bppo.yml")) as fh:
        packaged = yaml.safe_load(fh)[TOY]
    conf = tmp_path / "mine.yml"
    entry = {**packaged, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "gamma": 0.5}
    assert packaged["gamma"] != 0.5
    conf.write_text(yaml.safe_dump({TOY: entry}))
    cli.main(["train", *flags, "-conf", str(conf)])
    run2 = RUN[:-1] + "2"
    with open(f"{run2}/sb3_branching-HybridTarget-v0/args.yml") as fh:
        assert yaml.unsafe_load(fh)["conf_file"] == str(conf)
    with open(f"{run2}/sb3_branching-HybridTarget-v0/config.yml") as fh:
        assert dict(yaml.unsafe_load(fh))["gamma"] == 0.5
    assert os.path.isfile(f"{run2}/sb3_branching-HybridTarget-v0.zip")


# --- package data ---------------------------------------------------------------------------------------------------
def test_every_data_file_of_the_package_is_package_data() -> None:
    """Each non-Python file under sb3_branching/ (hyperparameter files, version.txt, py.typed) is in the wheel."""
    patterns = _package_data_patterns()
    data = _data_files()
    assert {f"hyperparams/{algo}.yml" for algo in ALGOS} | {"version.txt", "py.typed"} <= set(data)
    missing = [f for f in data if not any(fnmatch.fnmatch(f, p) for p in patterns)]
    assert missing == [], f"not in setup.cfg [options.package_data] sb3_branching = {patterns}"


def test_every_data_file_of_the_package_is_in_the_sdist_manifest() -> None:
    with open(os.path.join(ROOT, "MANIFEST.in")) as fh:
        lines = [shlex.split(line) for line in fh if line.strip() and not line.startswith("#")]
    included = {path for words in lines if words[0] == "include" for path in words[1:]}
    recursive = [(words[1], words[2:]) for words in lines if words[0] == "recursive-include"]
    assert "CHANGELOG.md" in included
    for path in _data_files():
        full = f"sb3_branching/{path}"
        folder, name = os.path.split(full)
        assert full in included or any(
            (folder == top or folder.startswith(top + "/")) and any(fnmatch.fnmatch(name, p) for p in patterns)
            for top, patterns in recursive
        ), f"{full} is not included by MANIFEST.in"


# --- version --------------------------------------------------------------------------------------------------------
def test_version_is_version_txt_and_has_a_changelog_section() -> None:
    with open(os.path.join(PACKAGE, "version.txt")) as fh:
        version = fh.read().strip()
    assert sb3_branching.__version__ == version
    assert re.fullmatch(r"\d+\.\d+\.\d+((a|b|rc)\d+)?(\.post\d+)?(\.dev\d+)?", version), version
    config = configparser.ConfigParser()
    config.read(os.path.join(ROOT, "setup.cfg"))
    assert config["metadata"]["version"] == "file: sb3_branching/version.txt"
    with open(os.path.join(ROOT, "CHANGELOG.md")) as fh:
        headings = [line[3:].strip() for line in fh if line.startswith("## ")]
    assert headings[0] == "Unreleased" and version in headings, headings


@pytest.mark.slow
def test_built_archives_hold_the_package_data_and_the_version(tmp_path) -> None:
    """``python -m build`` (the sdist, then the wheel from it): both have every data file, the wheel's metadata the
    version of version.txt."""
    pytest.importorskip("build")
    subprocess.run([sys.executable, "-m", "build", "--outdir", str(tmp_path), ROOT], check=True, capture_output=True)
    version = sb3_branching.__version__
    wheel = tmp_path / f"sb3_branching-{version}-py3-none-any.whl"
    with zipfile.ZipFile(wheel) as archive:
        assert {f"sb3_branching/{f}" for f in _data_files()} <= set(archive.namelist())
        metadata = archive.read(f"sb3_branching-{version}.dist-info/METADATA").decode()
    assert f"\nVersion: {version}\n" in metadata
    with tarfile.open(tmp_path / f"sb3_branching-{version}.tar.gz") as archive:
        names = set(archive.getnames())
    assert {f"sb3_branching-{version}/sb3_branching/{f}" for f in _data_files()} <= names
    assert f"sb3_branching-{version}/CHANGELOG.md" in names
