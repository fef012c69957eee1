"""The persistent compilation cache (jfdi._cache) and a run's timings (jfdi._timings): where
the cache lives and when it is off, an unwritable folder falling back to no cache, two
concurrent runs sharing one cold cache, a warm run compiling nothing, and the results
bit-identical with the cache off, cold and warm.

References: the numbers of a run with the cache off (the cache must change none of them),
and JAX's own count of the programs it compiled (``misses``) and loaded (``hits``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pandas as pd
from helpers import BASE_STUDY, JFDI

from jfdi import _cache

TINY = (
    BASE_STUDY.replace("t_end = 50.0", "t_end = 5.0")
    .replace("scenarios = 160", "scenarios = 16")
    .replace("calibration = 32", "calibration = 16")
)


def test_where_and_off(tmp_path):
    for off in ("off", "OFF", "0", "none"):
        path, reason = _cache.resolve({_cache.ENV: off})
        assert path is None and _cache.ENV in reason
    path, reason = _cache.resolve({_cache.ENV: str(tmp_path / "c")})
    assert path == tmp_path / "c" and reason is None
    assert [p.name for p in path.iterdir()] == [".lockfile"]  # the probe left nothing else
    default = _cache.default_dir()  # the user's cache folder (not created here)
    assert default.parts[-2:] == ("jfdi", "xla")


def test_unwritable_folder_falls_back(tmp_path):
    """A folder that cannot be made (a file in the way: root ignores permission bits) leaves
    the cache off with the reason, and compiling still works, without a warning."""
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "cache"
    path, reason = _cache.resolve({_cache.ENV: str(bad)})
    assert path is None and "not writable" in reason and str(bad) in reason
    code = (
        "import jfdi, jax, json\n"
        "jfdi.use_cpu_flags()\n"
        "assert int(jax.jit(lambda x: x + 1)(1)) == 2\n"
        "from jfdi._cache import status\n"
        "print(json.dumps(status()))\n"
    )
    env = {**os.environ, _cache.ENV: str(bad)}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    assert "Warning" not in p.stderr and "Traceback" not in p.stderr
    s = json.loads(p.stdout)
    assert not s["enabled"] and s["dir"] is None and "not writable" in s["reason"]


def _runs(study, runs, env):
    """``jfdi run`` of ``study`` into each folder of ``runs`` ``[(folder, JFDI_CACHE_DIR)]``,
    all at once; each folder's manifest."""
    procs = [
        subprocess.Popen(
            [*JFDI, "run", str(study), "--out", str(o)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**env, _cache.ENV: str(cache)},
        )
        for o, cache in runs
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        assert "Traceback" not in err and "persistent compilation cache" not in err
    return [json.loads((o / "manifest.json").read_text()) for o, _ in runs]


def _numbers(out):
    return pd.read_parquet(out / "scenarios.parquet"), json.loads(
        (out / "summary.json").read_text()
    )


def test_cache_shared_warm_and_off(env, tmp_path):
    """Two runs at once into one cold cache both succeed; a later run (another folder)
    compiles nothing; a run with the cache off (at the same time as that one) gives the same
    numbers, bit for bit."""
    study = tmp_path / "tiny.toml"
    study.write_text(TINY)
    cache = tmp_path / "cache"
    cold = _runs(study, [(tmp_path / "a", cache), (tmp_path / "b", cache)], env)
    for m in cold:
        assert m["compilation_cache"]["enabled"] and m["compilation_cache"]["dir"] == str(cache)
        assert m["compilation_cache"]["misses"] > 0
    warm, off = _runs(study, [(tmp_path / "warm", cache), (tmp_path / "off", "off")], env)
    c = warm["compilation_cache"]
    assert c["misses"] == 0 and c["hits"] > 0  # same model and settings: the same programs
    assert off["compilation_cache"] == {
        "enabled": False,
        "dir": None,
        "hits": None,
        "misses": None,
        "reason": f"{_cache.ENV}=off",
    }
    ref_df, ref_summary = _numbers(tmp_path / "off")
    for name in ("a", "b", "warm"):
        df, summary = _numbers(tmp_path / name)
        pd.testing.assert_frame_equal(df, ref_df, check_exact=True)
        assert summary == ref_summary
    t = warm["timings"]
    assert set(t) == {"startup", "calibration", "kernel", "report", "compile", "total"} | {
        "compile_parts"
    }
    assert all(v >= 0 for k, v in t.items() if k != "compile_parts")
    assert sum(t[k] for k in ("startup", "calibration", "kernel", "report", "compile")) <= (
        t["total"] + 1e-6
    )
