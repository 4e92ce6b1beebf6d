"""Where the shipped files are found: the repository, or <prefix>/share/drake-calib after a
non-editable install (which must carry every shipped file)."""
from pathlib import Path

import pytest

from drake_calib import paths
from drake_calib.errors import InputError

ROOT = Path(__file__).resolve().parents[1]


def test_every_shipped_file_is_in_the_wheel_manifest():
    tomllib = pytest.importorskip("tomllib")
    data_files = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    listed = {f for files in data_files.values() for f in files}
    for target, files in data_files.items():
        for f in files:
            assert (ROOT / f).is_file(), f"{f} is listed but does not exist"
            assert target == "share/drake-calib/" + str(Path(f).parent), f"{f} lands in {target}"
    shipped = {str(p.relative_to(ROOT)) for d in ("models", "setups", "data")
               for p in (ROOT / d).rglob("*") if p.is_file() and p.suffix != ".py"
               and "__pycache__" not in p.parts}
    assert shipped <= listed, f"not in pyproject's data-files: {sorted(shipped - listed)}"


def test_installed_share_directory_is_used_when_the_repository_is_absent(tmp_path, monkeypatch):
    share = tmp_path / "share" / "drake-calib"
    (share / "models" / "robots").mkdir(parents=True)
    (share / "setups").mkdir()
    (share / "data").mkdir()
    monkeypatch.delenv("DRAKE_CALIB_ROOT", raising=False)
    monkeypatch.setattr(paths, "_candidate_roots", lambda: [tmp_path / "no-repo", share])
    assert paths.project_root() == share
    monkeypatch.setattr(paths, "_candidate_roots", lambda: [tmp_path / "no-repo"])
    with pytest.raises(InputError, match="DRAKE_CALIB_ROOT"):
        paths.project_root()


def test_environment_variable_wins(tmp_path, monkeypatch):
    monkeypatch.setenv("DRAKE_CALIB_ROOT", str(tmp_path))
    assert paths.project_root() == tmp_path
