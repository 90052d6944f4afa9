"""The keyed numba cache (mponav._jit_cache): it cannot serve a stale cross-file kernel."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mponav import _jit_cache as jc

_PRIVATE = ("NUMBA_CACHE_DIR", "MPONAV_NUMBA_CACHE", "_MPONAV_NUMBA_CACHE_DIR",
            "_MPONAV_NUMBA_CACHE_USER", "XDG_CACHE_HOME")


def _clean_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in _PRIVATE}
    env.update(extra)
    return env


def _copy_package(dst):
    shutil.copytree(jc.PACKAGE_DIR, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return str(dst)


# --- (a) the key -------------------------------------------------------------------------


def test_source_files_are_every_py_file_of_the_package_but_the_uncompiled_parts():
    root = Path(jc.PACKAGE_DIR)
    every = sorted(
        p.relative_to(root).as_posix()
        for p in root.rglob("*.py")
        if "__pycache__" not in p.parts
    )
    assert jc.source_files(everything=True) == every
    expected = [f for f in every if not f.startswith(jc.NOT_COMPILED)]
    assert jc.source_files() == expected
    assert len(expected) > 25 and "estimators/ekf.py" in expected and "__init__.py" in expected
    assert "cli/main.py" not in expected and "evaluation/report_build.py" not in expected


def _imports(root: Path, rel: str) -> set[str]:
    """The package files ``rel`` imports (absolute ``mponav.`` imports, at any depth of the
    file: a function-level import counts too)."""
    import ast

    tree = ast.parse((root / rel).read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    out = set()
    for n in names:
        if n == "mponav" or not n.startswith("mponav."):
            continue
        path = n[len("mponav."):].replace(".", "/")
        for cand in (path + ".py", path + "/__init__.py"):
            if (root / cand).is_file():
                out.add(cand)
    return out


def test_no_module_that_compiled_code_can_see_imports_an_uncompiled_part():
    """What justifies NOT_COMPILED: from every file that keys the cache (the kernels and
    everything they import), no import chain reaches a file outside the key, so no value a
    kernel freezes at compile time can come from there."""
    root = Path(jc.PACKAGE_DIR)
    keyed = set(jc.source_files())
    kernels = [f for f in keyed if "njit" in (root / f).read_text(encoding="utf-8")]
    assert "estimators/ahrs_core.py" in kernels and "models/strapdown.py" in kernels
    seen, todo = set(), list(kernels)
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        todo += _imports(root, f)
    assert seen <= keyed, f"compiled code can see unkeyed files: {sorted(seen - keyed)}"


def test_key_changes_with_every_source_file_and_not_otherwise(tmp_path):
    pkg = _copy_package(tmp_path / "a" / "mponav")
    base = jc.cache_key(pkg)
    assert len(base) == 16 and int(base, 16) >= 0
    # the key is on contents, not on where the tree lies
    assert jc.cache_key(_copy_package(tmp_path / "b" / "mponav")) == base

    seen = {base}
    files = jc.source_files(pkg)
    for rel in files:
        path = os.path.join(pkg, rel)
        data = Path(path).read_bytes()
        Path(path).write_bytes(data + b"\n# edited\n")
        key = jc.cache_key(pkg)
        assert key not in seen, f"editing {rel} did not change the key"
        seen.add(key)
        Path(path).write_bytes(data)
        assert jc.cache_key(pkg) == base, f"restoring {rel} did not restore the key"
    assert len(seen) == len(files) + 1

    # a one-character edit with the size unchanged
    path = os.path.join(pkg, "estimators", "ekf.py")
    data = Path(path).read_bytes()
    i = data.index(b"=")
    Path(path).write_bytes(data[:i] + b"!" + data[i + 1 :])
    assert jc.cache_key(pkg) != base
    Path(path).write_bytes(data)

    # not otherwise: mtimes, caches, compiled files, non-Python files
    later = time.time() + 100.0
    for rel in files:
        os.utime(os.path.join(pkg, rel), (later, later))
    os.makedirs(os.path.join(pkg, "models", "__pycache__"), exist_ok=True)
    Path(pkg, "models", "__pycache__", "ahrs.wrap-40.py311.nbi").write_bytes(b"x")
    Path(pkg, "models", "__pycache__", "stale.py").write_text("K = 1\n")
    Path(pkg, "notes.txt").write_text("not a source\n")
    assert jc.cache_key(pkg) == base

    # a new, removed or renamed module changes it
    Path(pkg, "models", "extra.py").write_text("")
    assert jc.cache_key(pkg) not in seen
    os.remove(os.path.join(pkg, "models", "extra.py"))
    assert jc.cache_key(pkg) == base
    os.rename(os.path.join(pkg, "earth.py"), os.path.join(pkg, "earth2.py"))
    assert jc.cache_key(pkg) not in seen


def test_key_changes_with_numba_numpy_or_python(monkeypatch):
    base = jc.cache_key()
    real = jc._install_stamp
    assert b"numba" in real("numba") and b"numpy" in real("numpy")
    for module in ("numba", "numpy"):
        with monkeypatch.context() as m:
            m.setattr(jc, "_install_stamp", lambda mod, _m=module: real(mod) + b"!" * (mod == _m))
            assert jc.cache_key() != base
    with monkeypatch.context() as m:
        m.setattr(sys, "version", sys.version + " other")
        assert jc.cache_key() != base
    assert jc.cache_key() == base


# --- where the folder lies ---------------------------------------------------------------


def test_resolve_default_user_dir_child_and_fallbacks(tmp_path, monkeypatch):
    key = jc.cache_key()
    xdg = tmp_path / "xdg"
    path = jc.resolve(environ={"XDG_CACHE_HOME": str(xdg)})
    assert path == str(xdg / "mponav" / "numba" / key) and os.path.isdir(path)

    # the user's own NUMBA_CACHE_DIR is kept: a keyed sub-folder of it
    user = tmp_path / "user"
    assert jc.resolve(environ={"NUMBA_CACHE_DIR": str(user)}) == str(user / f"mponav-{key}")

    # a child of a process that set it (NUMBA_CACHE_DIR == the marker): no nesting
    env = {"XDG_CACHE_HOME": str(xdg), "NUMBA_CACHE_DIR": path, "_MPONAV_NUMBA_CACHE_DIR": path,
           "_MPONAV_NUMBA_CACHE_USER": ""}
    assert jc.resolve(environ=env) == path
    env.update(NUMBA_CACHE_DIR=str(user / f"mponav-{key}"),
               _MPONAV_NUMBA_CACHE_DIR=str(user / f"mponav-{key}"),
               _MPONAV_NUMBA_CACHE_USER=str(user))
    assert jc.resolve(environ=env) == str(user / f"mponav-{key}")

    # not writable (the base is a file): a temporary folder
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    os.makedirs(tmp_path / "tmp")
    (tmp_path / "blocked").write_text("")
    uid = os.getuid() if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")
    got = jc.resolve(environ={"XDG_CACHE_HOME": str(tmp_path / "blocked")})
    assert got == str(tmp_path / "tmp" / f"mponav-numba-{uid}" / key)

    # off: a fresh temporary folder, not the persistent one
    off = jc.resolve(environ={"XDG_CACHE_HOME": str(xdg), "MPONAV_NUMBA_CACHE": "off"})
    assert off.startswith(str(tmp_path / "tmp" / "mponav-numba-off-")) and os.path.isdir(off)


def test_prune_keeps_the_newest_and_touches_nothing_else(tmp_path):
    base = tmp_path / "xdg" / "mponav" / "numba"
    old = []
    for i in range(6):
        p = base / f"{i:016x}"
        p.mkdir(parents=True)
        os.utime(p, (1000.0 + i, 1000.0 + i))
        old.append(p)
    (base / "not-a-key").mkdir()
    path = jc.resolve(environ={"XDG_CACHE_HOME": str(tmp_path / "xdg")})
    left = sorted(os.listdir(base))
    assert os.path.basename(path) in left and "not-a-key" in left
    assert sorted(p.name for p in old if p.exists()) == [p.name for p in old[-(jc.KEEP - 1):]]
    assert len(left) == jc.KEEP + 1

    # in a user's NUMBA_CACHE_DIR only mponav-<key> folders are pruned
    user = tmp_path / "user"
    for i in range(6):
        (user / f"{i:016x}").mkdir(parents=True)
        (user / f"mponav-{i:016x}").mkdir()
    jc.resolve(environ={"NUMBA_CACHE_DIR": str(user)})
    names = os.listdir(user)
    assert sum(n.startswith("mponav-") for n in names) == jc.KEEP
    assert sum(not n.startswith("mponav-") for n in names) == 6


# --- (b) end to end: a kernel calling another file's function and constant ---------------

_CONSTS = '''
from numba import njit

K = {k!r}


@njit(cache=True)
def callee(x):
    return x + K
'''

_KERN = '''
from numba import njit

from tinypkg.consts import K, callee


@njit(cache=True)
def kernel(x):
    return callee(x) + K
'''

_INIT = '''
import os

if os.environ.get("TINY_KEYED") == "1":
    from tinypkg import _jit_cache

    _jit_cache.configure()
'''

_RUN = '''
import json, numba
import tinypkg.kern as k
v = k.kernel(0.0)
print(json.dumps({"v": v, "hits": sum(k.kernel.stats.cache_hits.values()),
                  "misses": sum(k.kernel.stats.cache_misses.values()),
                  "cache_dir": numba.config.CACHE_DIR, "cache_path": k.kernel._cache.cache_path}))
'''


def _tiny(root, k):
    pkg = root / "tinypkg"
    pkg.mkdir(parents=True)
    shutil.copy(os.path.join(jc.PACKAGE_DIR, "_jit_cache.py"), pkg / "_jit_cache.py")
    (pkg / "__init__.py").write_text(_INIT)
    (pkg / "consts.py").write_text(_CONSTS.format(k=k))
    (pkg / "kern.py").write_text(_KERN)
    return pkg


def _run(root, env):
    out = subprocess.run([sys.executable, "-c", _RUN], cwd=root, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("keyed", [True, False], ids=["keyed", "numba-default"])
def test_end_to_end_edit_of_the_callee_file(tmp_path, keyed):
    root = tmp_path / "proj"
    pkg = _tiny(root, 10.5)
    xdg = tmp_path / "xdg"
    env = _clean_env(PYTHONPATH=str(root), XDG_CACHE_HOME=str(xdg),
                     TINY_KEYED="1" if keyed else "0")

    first = _run(root, env)
    assert first["v"] == 21.0 and first["hits"] == 0 and first["misses"] == 1
    again = _run(root, env)  # unchanged: served from the cache
    assert again["v"] == 21.0 and again["hits"] == 1 and again["misses"] == 0

    (pkg / "consts.py").write_text(_CONSTS.format(k=65.0))  # only the callee's file
    after = _run(root, env)
    in_tree = list((pkg / "__pycache__").glob("*.nb[ic]")) if (pkg / "__pycache__").exists() else []
    if keyed:
        assert after["v"] == 130.0 and after["hits"] == 0 and after["misses"] == 1
        base = xdg / "mponav" / "numba"
        assert Path(first["cache_dir"]).parent == base
        assert after["cache_dir"] != first["cache_dir"]
        assert after["cache_path"].startswith(after["cache_dir"] + os.sep)
        assert not in_tree  # nothing cached next to the sources
    else:  # numba's own per-file cache: the stale inlined copy comes back
        assert after["v"] == 21.0 and after["hits"] == 1
        assert after["cache_dir"] == "" and in_tree


# --- (c) after `import mponav` --------------------------------------------------------------

_PROBE = '''
import json, os, subprocess, sys
{pre}
import mponav, numba
from mponav import _jit_cache
from mponav.models.ahrs import quat_mul
before = numba.config.CACHE_DIR
os.environ["NUMBA_DISABLE_PERFORMANCE_WARNINGS"] = "1"   # makes reload_config() re-read the env
numba.core.config.reload_config()
child = subprocess.run([sys.executable, "-c",
                        "import mponav, numba; print(numba.config.CACHE_DIR)"],
                       capture_output=True, text=True, check=True).stdout.strip()
print(json.dumps({{"dir": before, "after_reload": numba.config.CACHE_DIR, "child": child,
                  "active": _jit_cache.active_dir, "key": _jit_cache.cache_key(),
                  "kernel": quat_mul._cache.cache_path}}))
'''


@pytest.mark.parametrize("pre", ["", "import numba"], ids=["mponav-first", "numba-first"])
@pytest.mark.parametrize("user", [False, True], ids=["default", "user-NUMBA_CACHE_DIR"])
def test_cache_dir_in_effect_after_import(tmp_path, pre, user):
    env = _clean_env(XDG_CACHE_HOME=str(tmp_path / "xdg"))
    if user:
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", _PROBE.format(pre=pre)], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if user:
        keyed = str(tmp_path / "mine" / f"mponav-{r['key']}")
    else:
        keyed = str(tmp_path / "xdg" / "mponav" / "numba" / r["key"])
    assert r["dir"] == r["active"] == keyed
    assert r["after_reload"] == keyed and r["child"] == keyed
    assert r["kernel"].startswith(keyed + os.sep)
