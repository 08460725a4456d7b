"""The seed cache shipped with the package (``core/kernels/seed/``, ``scripts/make_seed_cache.py``).

- a miss whose key is a seed entry copies that entry into the user's cache; other keys miss;
  ``SEMIDAE_SEED_CACHE=0`` and a disabled cache ignore the seed;
- the shipped seed's keys are the ones the current code computes for the paper's setup (a forgotten
  regeneration fails here);
- ``semidae train`` of the paper's setup from an empty cache imports no SymPy when the seed is
  valid, and writes the same ``model.json``, byte for byte, as a first run that generates everything.
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

from semidae.core.kernels import kernel_cache

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("make_seed_cache", ROOT / "scripts" / "make_seed_cache.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


make_seed = _script()


@pytest.fixture()
def seeded(tmp_path, monkeypatch):
    """A seed folder with one ``kernels`` entry, and an empty user cache."""
    seed = tmp_path / "seed"
    (seed / "kernels").mkdir(parents=True)
    raw = json.dumps({"source": "x = 1\n"}).encode()
    (seed / "kernels" / "abc.json").write_bytes(raw)
    monkeypatch.setattr(kernel_cache, "SEED_DIR", seed)
    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("SEMIDAE_SEED_CACHE", raising=False)
    return tmp_path / "cache", raw


def test_a_seed_entry_fills_a_miss_and_is_copied_into_the_cache(seeded):
    cache, raw = seeded
    assert kernel_cache.load("abc") == {"source": "x = 1\n"}
    assert (cache / "kernels" / "abc.json").read_bytes() == raw
    assert kernel_cache.load("abd") is None and kernel_cache.load("abc", kind="models") is None


def test_the_users_entry_wins_over_the_seed(seeded):
    cache, _ = seeded
    kernel_cache.save("abc", {"source": "x = 2\n"})
    assert kernel_cache.load("abc") == {"source": "x = 2\n"}


@pytest.mark.parametrize("variable", ["SEMIDAE_SEED_CACHE", "SEMIDAE_KERNEL_CACHE"])
def test_the_seed_can_be_switched_off(seeded, monkeypatch, variable):
    cache, _ = seeded
    monkeypatch.setenv(variable, "0")
    assert kernel_cache.load("abc") is None
    assert not (cache / "kernels" / "abc.json").exists()


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """The paper's recordings and a first training run with the seed off (everything generated):
    (folder, entries the code computes)."""
    folder = tmp_path_factory.mktemp("seed-generated")
    return folder, make_seed.generate(folder)


def _versions_match() -> tuple[bool, str]:
    shipped = (make_seed.manifest() or {}).get("versions")
    here = make_seed.versions()
    return shipped == here, f"seed made with {shipped}, installed {here}"


def test_the_shipped_seed_has_the_keys_the_code_computes(generated):
    """Fails when code the keys digest changed and ``python scripts/make_seed_cache.py`` was not run."""
    manifest = make_seed.manifest()
    assert manifest is not None, "core/kernels/seed/manifest.json missing: run python scripts/make_seed_cache.py"
    shipped = {p.relative_to(make_seed.SEED).as_posix() for p in make_seed.SEED.glob("*/*.json")}
    assert shipped == set(manifest["entries"])
    match, why = _versions_match()
    if not match:  # the keys digest the libraries' versions too: here the seed misses (still correct)
        pytest.skip(f"the seed's keys depend on library versions: {why}")
    _, found = generated
    expected = set(manifest["entries"])
    if make_seed.law_values_digest() != manifest["law_values"]:  # this CPU rounds the law otherwise:
        found = {r: raw for r, raw in found.items() if not r.startswith("pretrain/")}  # that entry misses
        expected = {r for r in expected if not r.startswith("pretrain/")}
    assert set(found) == expected, (
        "the shipped seed is stale (the code that makes its entries changed): run python scripts/make_seed_cache.py")
    for rel, raw in found.items():
        assert (make_seed.SEED / rel).read_bytes() == raw, rel


def test_a_first_train_loads_the_seed_without_sympy_and_writes_the_same_model(generated):
    match, why = _versions_match()
    if not match:
        pytest.skip(f"the seed misses with these library versions: {why}")
    folder, found = generated
    cache = folder / "cache-seeded"
    python, *args = make_seed.cli(*make_seed.TRAIN, "--out", "seeded")
    r = make_seed.run([python, "-X", "importtime", *args], folder, cache, seed=True)
    imported = {m.group(1) for m in re.finditer(r"^import time:.*\|\s*([\w.]+)\s*$", r.stderr, re.M)}
    assert "numpy" in imported  # the import log is read at all
    assert not {m for m in imported if m == "sympy" or m.startswith("sympy.")}, "SymPy imported on a seeded run"
    assert (folder / "seeded" / "model.json").read_bytes() == (folder / "generated" / "model.json").read_bytes()
    # every entry the run wrote is the seed's, byte for byte (the seed also holds synth's); only the
    # compiled library was made
    written = make_seed.entries(cache)
    assert written and all(found.get(rel) == raw for rel, raw in written.items())
    assert list((cache / "native").glob("*.so")) or not _has_compiler()


def _has_compiler() -> bool:
    import shutil

    return shutil.which("cc") is not None or shutil.which("gcc") is not None


@pytest.mark.slow
def test_the_wheel_ships_the_seed_as_text_only(tmp_path):
    """``pip wheel .`` holds every seed file, byte for byte, and no compiled library."""
    import subprocess
    import sys
    import zipfile

    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = tmp_path.glob("semidae-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        inside = {n: z.read(n) for n in names if n.startswith("semidae/core/kernels/seed/")}
    shipped = {f"semidae/core/kernels/seed/{p.relative_to(make_seed.SEED).as_posix()}": p.read_bytes()
               for p in make_seed.SEED.rglob("*.json")}
    assert len(shipped) == len(make_seed.manifest()["entries"]) + 1 and inside == shipped
    assert not [n for n in names if n.endswith((".so", ".o", ".dll", ".dylib"))]
