"""The first ``mponav run`` of a method before its kernels are compiled (mponav.cli.compile).

A short log then runs the same code uncompiled and gives the compiled run's output; the
method's kernels compile in the background; a compiled run of a method marks it ready, so
the next short log runs compiled.  The background compile itself (a minute) is started and
stopped here, not waited for.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from mponav import _jit_cache
from mponav.cli import compile as jit
from mponav.cli.main import main
from mponav.io import write_native
from mponav.sim import simulate


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("first") / "log"
    write_native(simulate("car", seed=3, duration_s=15.0), path)
    return path


def _cold_env(tmp_path):
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "_MPONAV_NUMBA_CACHE_DIR", "_MPONAV_NUMBA_CACHE_USER",
                        "MPONAV_NUMBA_CACHE", jit.ENV_FIRST_RUN, "NUMBA_DISABLE_JIT")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # an empty compile cache
    return env


def test_a_cold_short_run_is_uncompiled_equal_and_starts_the_compile(short_log, tmp_path, capsys):
    assert main(["-q", "run", str(short_log), "--method", "ekf", "--out", str(tmp_path / "c.csv")]) == 0
    res = subprocess.run([sys.executable, "-m", "mponav", "run", str(short_log), "--method", "ekf",
                          "--out", str(tmp_path / "u.csv")], env=_cold_env(tmp_path),
                         capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr
    assert "ran the same code uncompiled" in res.stderr and "background (pid" in res.stderr
    pid = int(res.stderr.split("background (pid ")[1].split(",")[0])
    try:
        (folder,) = (tmp_path / "cache" / "mponav" / "numba").iterdir()
        assert (folder / ".compiling-ekf").exists()  # the lock: no second compile meanwhile
        assert not (folder / ".ready-ekf").exists()
        again = subprocess.run([sys.executable, "-m", "mponav", "run", str(short_log), "--method",
                                "ekf", "--out", str(tmp_path / "u2.csv")], env=_cold_env(tmp_path),
                               capture_output=True, text=True, timeout=300, check=False)
        assert again.returncode == 0 and "already under way" in again.stderr
    finally:
        try:
            os.killpg(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    # the uncompiled run wrote what the compiled one writes, byte for byte
    assert (tmp_path / "u.csv").read_bytes() == (tmp_path / "c.csv").read_bytes()


def test_a_compiled_run_marks_its_method_ready(short_log, tmp_path, monkeypatch):
    monkeypatch.setattr(_jit_cache, "active_dir", str(tmp_path))
    monkeypatch.setattr(_jit_cache, "persistent", True)
    assert not _jit_cache.ready("mpo")
    assert main(["-q", "run", str(short_log), "--method", "mpo", "--out", str(tmp_path / "o.csv")]) == 0
    assert _jit_cache.ready("mpo") and not _jit_cache.ready("ekf")
    assert main(["-q", "compile", "--methods", "ekf"]) == 0
    assert _jit_cache.ready("ekf")
    monkeypatch.setattr(_jit_cache, "persistent", False)  # MPONAV_NUMBA_CACHE=off: no markers
    assert not _jit_cache.ready("ekf")


def test_what_runs_compiled_in_any_case(short_log, tmp_path, monkeypatch):
    monkeypatch.setattr(_jit_cache, "active_dir", str(tmp_path))
    monkeypatch.setattr(_jit_cache, "persistent", True)
    monkeypatch.delenv(jit.ENV_FIRST_RUN, raising=False)
    # numba already imported (this process): the JIT cannot be switched off any more
    assert "numba" in sys.modules and not jit.begin_uncompiled("ekf", str(short_log))
    monkeypatch.delitem(sys.modules, "numba")  # as in a fresh process
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "0")
    assert not jit.begin_uncompiled("vqf", str(short_log))  # a peer: nothing of ours compiles
    monkeypatch.setattr(jit, "UNCOMPILED_MAX_BYTES", 1000)
    assert not jit.begin_uncompiled("ekf", str(short_log))  # a long log compiles in the run
    monkeypatch.setattr(jit, "UNCOMPILED_MAX_BYTES", 3 << 20)
    monkeypatch.setenv(jit.ENV_FIRST_RUN, "0")
    assert not jit.begin_uncompiled("ekf", str(short_log))  # switched off
    monkeypatch.delenv(jit.ENV_FIRST_RUN)
    _jit_cache.mark_ready("ekf")
    assert not jit.begin_uncompiled("ekf", str(short_log))  # compiled already
    assert jit.begin_uncompiled("ins-ekf", str(short_log))  # the one case that runs uncompiled
    assert os.environ["NUMBA_DISABLE_JIT"] == "1"  # (monkeypatch restores it)


def test_compile_refuses_an_unknown_method(capsys):
    assert main(["compile", "--methods", "ekf,vqf"]) == 2
    assert "vqf" in capsys.readouterr().err
