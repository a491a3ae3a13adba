"""`rdv bench faults [--quick] [--json]`: the fault scenarios of issue 9 and a long decoder fuzz.

Scenarios: the tests of tests/integration/test_faults.py (real processes over loopback Zenoh),
run by pytest in a subprocess, slow ones included (`--quick`: a short subset). A scenario
passed when its test passed; a strict xfail (a gap in flight named in the test) counts as
failed, with its name listed.

Fuzz: `interfaces.msgs.decode` for every message type, on random bytes, random bodies behind
valid envelopes and mutated valid messages (bit flips, truncations, insertions, splices, a
changed envelope), each decoded both untyped and as its own type. A failure is any exception
other than `DecodeError`, an input that takes longer than `--max-input-s`, or a resident-set
growth above `--max-rss-growth-mb` over the run (bounded memory). 100,000 inputs (`--quick`:
10,000).

Last stdout line: one JSON object with `scenarios`, `passed`, `failed` (names), `fuzz_inputs`,
`fuzz_failures`, plus `xfailed` (names), `fuzz_max_input_ms`, `fuzz_rss_growth_mb`, `wall_s`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

from interfaces import msgs

REPO_ROOT = Path(__file__).resolve().parents[1]
TEST_FILE = "tests/integration/test_faults.py"
QUICK_SELECTION = "kill_flight or config_field or newer_major_version_refused or stalled_300ms or without_permission"


# ------------------------------------------------------------------ scenarios
def run_scenarios(quick: bool, timeout_s: float) -> dict:
    """pytest on the scenario file in a subprocess; outcomes per test from its JUnit XML."""
    xml = Path(tempfile.mkdtemp(prefix="rdv-bench-faults-")) / "junit.xml"
    cmd = [sys.executable, "-m", "pytest", TEST_FILE, "-q", "-p", "no:cacheprovider", f"--junitxml={xml}", "-rN"]
    cmd += ["-k", QUICK_SELECTION] if quick else ["-m", "slow or not slow"]
    try:
        proc = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout_s)
        tail = proc.stdout.strip().splitlines()[-1:] if proc.stdout else []
    except subprocess.TimeoutExpired:
        tail = [f"pytest timed out after {timeout_s} s"]
    passed, failed, xfailed = [], [], []
    if xml.exists():
        for case in ET.parse(xml).getroot().iter("testcase"):
            name = case.get("name", "?")
            skipped = case.find("skipped")
            if case.find("failure") is not None or case.find("error") is not None:
                failed.append(name)
            elif skipped is not None and "xfail" in (skipped.get("type", "") + skipped.get("message", "")):
                failed.append(name)
                xfailed.append(name)
            elif skipped is not None:
                continue
            else:
                passed.append(name)
    return {"passed": passed, "failed": failed, "xfailed": xfailed, "pytest": " ".join(tail)}


# ----------------------------------------------------------------------- fuzz
def _fill(m, rng: np.random.Generator, depth: int = 0) -> None:
    """Set every field of `m` to a random value (sub-messages to depth 3, a few repeated items)."""
    for f in m.DESCRIPTOR.fields:
        rep = f.is_repeated
        n = int(rng.integers(0, 4)) if rep else 1
        if f.type == FieldDescriptor.TYPE_MESSAGE:
            if f.message_type.GetOptions().map_entry:
                target = getattr(m, f.name)
                for i in range(n):
                    target[f"k{i}"] = f"v{rng.integers(1000)}"
                continue
            if depth >= 3:
                continue
            for _ in range(n):
                sub = getattr(m, f.name).add() if rep else getattr(m, f.name)
                _fill(sub, rng, depth + 1)
            continue
        for _ in range(n):
            v = _scalar(f, rng)
            if rep:
                getattr(m, f.name).append(v)
            else:
                setattr(m, f.name, v)


def _scalar(f, rng: np.random.Generator):
    t = f.type
    if t in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        return float(rng.choice([rng.normal() * 10.0 ** int(rng.integers(-6, 6)), np.nan, np.inf, 0.0]))
    if t == FieldDescriptor.TYPE_BOOL:
        return bool(rng.integers(2))
    if t == FieldDescriptor.TYPE_STRING:
        return "".join(chr(int(c)) for c in rng.integers(32, 0x2FF, size=int(rng.integers(0, 20))))
    if t == FieldDescriptor.TYPE_BYTES:
        return rng.bytes(int(rng.integers(0, 64)))
    if t == FieldDescriptor.TYPE_ENUM:
        return int(rng.choice([v.number for v in f.enum_type.values]))
    if t in (FieldDescriptor.TYPE_INT32, FieldDescriptor.TYPE_SINT32, FieldDescriptor.TYPE_SFIXED32):
        return int(rng.integers(-(2**31), 2**31 - 1))
    if t in (FieldDescriptor.TYPE_UINT32, FieldDescriptor.TYPE_FIXED32):
        return int(rng.integers(0, 2**32 - 1))
    if t in (FieldDescriptor.TYPE_INT64, FieldDescriptor.TYPE_SINT64, FieldDescriptor.TYPE_SFIXED64):
        return int(rng.integers(-(2**62), 2**62))
    return int(rng.integers(0, 2**63 - 1))  # uint64 / fixed64


def _mutate(data: bytes, rng: np.random.Generator, corpus: list[bytes]) -> bytes:
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 5))):
        op = int(rng.integers(7))
        if op == 0 and b:  # bit flips
            for _ in range(int(rng.integers(1, 8))):
                i = int(rng.integers(len(b)))
                b[i] ^= 1 << int(rng.integers(8))
        elif op == 1 and b:  # truncate
            del b[int(rng.integers(len(b))) :]
        elif op == 2:  # insert random bytes
            i = int(rng.integers(len(b) + 1))
            b[i:i] = rng.bytes(int(rng.integers(1, 16)))
        elif op == 3 and b:  # overwrite a run
            i = int(rng.integers(len(b)))
            n = int(rng.integers(1, 16))
            b[i : i + n] = rng.bytes(n)
        elif op == 4:  # splice with another message
            other = corpus[int(rng.integers(len(corpus)))]
            cut = int(rng.integers(len(b) + 1))
            b = b[:cut] + other[int(rng.integers(len(other) + 1)) :]
        elif op == 5 and len(b) >= msgs.ENVELOPE_SIZE:  # envelope: major/minor/type id bytes
            b[int(rng.integers(3, msgs.ENVELOPE_SIZE))] = int(rng.integers(256))
        elif op == 6 and b:  # huge varint length prefix at a random spot
            i = int(rng.integers(len(b)))
            b[i:i] = bytes([0x0A, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F])
    return bytes(b)


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 2**20
    except OSError:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_fuzz(n_inputs: int, seed: int = 0, max_input_s: float = 0.5, max_rss_growth_mb: float = 64.0) -> dict:
    rng = np.random.default_rng(seed)
    specs = list(msgs.SPECS.values())
    corpus: list[tuple[msgs.MessageSpec, bytes]] = []
    for spec in specs:
        for _ in range(8):
            m = spec.cls()
            _fill(m, rng)
            corpus.append((spec, msgs.encode(m)))
    raw_corpus = [d for _, d in corpus]
    # warm up (imports, caches) before the memory baseline
    for _, d in corpus:
        msgs.decode(d)
    rss0 = _rss_mb()
    failures: list[str] = []
    n_fail = 0
    worst = 0.0
    t0 = time.perf_counter()
    for i in range(n_inputs):
        kind = i % 4
        spec = specs[int(rng.integers(len(specs)))]
        if kind == 0:  # random bytes, sometimes starting with the magic
            data = rng.bytes(int(rng.integers(0, 512)))
            if rng.random() < 0.5:
                data = msgs.MAGIC + data
        elif kind == 1:  # random body behind a valid envelope
            data = msgs.envelope(spec) + rng.bytes(int(rng.integers(0, 512)))
        else:  # mutated valid message
            spec, base = corpus[int(rng.integers(len(corpus)))]
            data = _mutate(base, rng, raw_corpus)
        for expected in (None, spec.cls):
            t = time.perf_counter()
            try:
                msgs.decode(data, expected)
            except msgs.DecodeError:
                pass
            except Exception as exc:  # noqa: BLE001 - exactly what the fuzz looks for
                n_fail += 1
                if len(failures) < 10:
                    failures.append(f"{spec.name}: {type(exc).__name__}: {exc} on {data[:40].hex()}")
            dt = time.perf_counter() - t
            worst = max(worst, dt)
            if dt > max_input_s:
                n_fail += 1
                if len(failures) < 10:
                    failures.append(f"{spec.name}: decode took {dt:.3f} s on {len(data)} bytes")
    wall = time.perf_counter() - t0
    growth = _rss_mb() - rss0
    if growth > max_rss_growth_mb:
        n_fail += 1
        failures.append(f"resident set grew {growth:.1f} MB over the fuzz (limit {max_rss_growth_mb} MB)")
    return {
        "fuzz_inputs": n_inputs,
        "fuzz_failures": n_fail,
        "fuzz_failure_examples": failures,
        "fuzz_types": len(specs),
        "fuzz_max_input_ms": round(worst * 1e3, 3),
        "fuzz_rss_growth_mb": round(growth, 2),
        "fuzz_wall_s": round(wall, 2),
    }


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="rdv bench faults", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few scenarios and 10,000 fuzz inputs (< 60 s)")
    ap.add_argument("--json", action="store_true", help="only the JSON line")
    ap.add_argument("--fuzz-inputs", type=int, default=None, help="override the number of fuzz inputs")
    ap.add_argument("--no-scenarios", action="store_true", help="fuzz only")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.fuzz_inputs is not None and args.fuzz_inputs < 1:
        print("rdv bench faults: --fuzz-inputs must be >= 1", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    n = args.fuzz_inputs or (10_000 if args.quick else 100_000)
    fuzz = run_fuzz(n, args.seed)
    if not args.json:
        print(f"fuzz: {fuzz['fuzz_inputs']} inputs over {fuzz['fuzz_types']} types, {fuzz['fuzz_failures']} failures, "
              f"worst input {fuzz['fuzz_max_input_ms']} ms, RSS growth {fuzz['fuzz_rss_growth_mb']} MB")  # fmt: skip
        for f in fuzz["fuzz_failure_examples"]:
            print("  " + f)
    sc = {"passed": [], "failed": [], "xfailed": [], "pytest": "skipped"}
    if not args.no_scenarios:
        sc = run_scenarios(args.quick, timeout_s=50.0 if args.quick else 3600.0)
        if not args.json:
            print(f"scenarios: {sc['pytest']}")
            for name in sc["failed"]:
                print(f"  FAILED{' (strict xfail: a known gap)' if name in sc['xfailed'] else ''}: {name}")
    out = {
        "scenarios": len(sc["passed"]) + len(sc["failed"]),
        "passed": len(sc["passed"]),
        "failed": sc["failed"],
        "xfailed": sc["xfailed"],
        "fuzz_inputs": fuzz["fuzz_inputs"],
        "fuzz_failures": fuzz["fuzz_failures"],
        "fuzz_max_input_ms": fuzz["fuzz_max_input_ms"],
        "fuzz_rss_growth_mb": fuzz["fuzz_rss_growth_mb"],
        "quick": bool(args.quick),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
