"""Warm-start look-up table: file format, content hash, nearest-neighbour lookup.

File: one `.npz` holding named arrays plus `meta_json` (a JSON text array: format version,
scenario description). The content hash is the sha256 over the canonical serialisation of every
array (sorted by name; for each: name, dtype, shape, little-endian C-order bytes), the meta JSON
included. Flight loads a LUT by hash: a file whose recomputed hash differs from the requested or
recorded one, or whose format version differs from `FORMAT_VERSION`, is refused with a
`LutError` naming both values.

Arrays (N rows: one per sampled Target state and candidate start delay):
- `entry` (N,) index of the sampled state; `q_WT0` (N, 4) its attitude at the query time (scalar
  last, w >= 0), `w_T0` (N, 3) [rad/s] in T;
- `delay_s` (N,) the start delay of the row; `q_WT_start` (N, 4), `w_T_start` (N, 3) the Target
  state at the approach start (what the solution really depends on);
- `P_free_rel` (N, n, 3) [m] solution control points relative to the Target CoM;
- `bc_rel` (N, 4, 3) the boundary conditions it was solved for ([p0, v0, p_MP, v_MP], positions
  relative to the Target CoM; the planner corrects the guess linearly for the query's);
- `cost` (N,) [N^2 s] (tables built before 2026-12-24, among them `assets/case_study_lut.npz`,
  hold the integral of |a|^2 [m^2/s^3] instead, 1/m^2 of it: rows are compared only within one
  table), `feasible` (N,) bool (infeasible entries are kept as a record, never used);
- `J_T` (3, 3) the inertia the table was built for (any positive multiple tumbles identically),
  `p_T_MP` (3,), `p_WC0_rel` (3,) nominal Chaser start relative to the Target CoM, `t_f_s`,
  `degree`, `n_free`.

Normalised parameter space for the nearest neighbour: an attitude difference counts its
rotation angle [rad]; an angular-velocity difference counts |dw| * t_f [rad], the attitude
error it produces over one approach. distance^2 = angle(q_a, q_b)^2 + (t_f |w_a - w_b|)^2.
The lookup compares the query's Target state propagated to every candidate start delay with
every row's state at its approach start (`candidates`). The planner (`lut=`) takes the nearest
row of a delay as that delay's guess when it is a close match; it does not reorder the delays.
`warm_start` (a single WarmStart) picks the cheapest well-matched delay. Because only the
inertia's ratios matter, the query's J_T is compared to the table's up to scale.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flight.planning.planner import WarmStart

FORMAT_VERSION = 1
ARRAY_KEYS = (
    "entry",
    "q_WT0",
    "w_T0",
    "delay_s",
    "q_WT_start",
    "w_T_start",
    "P_free_rel",
    "bc_rel",
    "cost",
    "feasible",
    "J_T",
    "p_T_MP",
    "p_WC0_rel",
    "t_f_s",
    "degree",
    "n_free",
)


class LutError(ValueError):
    """A LUT file cannot be used (hash, version, shape or scenario mismatch)."""


def canonical_quat(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def content_hash(arrays: dict[str, np.ndarray], meta_json: str) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        if a.dtype.byteorder == ">":
            a = a.byteswap().view(a.dtype.newbyteorder("<"))
        h.update(name.encode())
        h.update(str(a.dtype.str).encode())
        h.update(str(tuple(a.shape)).encode())
        h.update(a.tobytes())
    h.update(b"meta_json")
    h.update(meta_json.encode())
    return h.hexdigest()


@dataclass
class Lut:
    arrays: dict[str, np.ndarray]
    meta: dict
    hash: str

    @property
    def n_entries(self) -> int:
        return int(len(self.arrays["q_WT0"]))

    @classmethod
    def from_entries(cls, arrays: dict[str, np.ndarray], meta: dict | None = None) -> Lut:
        missing = [k for k in ARRAY_KEYS if k not in arrays]
        if missing:
            raise LutError(f"LUT arrays missing: {missing}")
        arrs = {k: np.asarray(arrays[k]) for k in ARRAY_KEYS}
        arrs["q_WT0"] = canonical_quat(arrs["q_WT0"]) if len(arrs["q_WT0"]) else arrs["q_WT0"].reshape(0, 4)
        arrs["feasible"] = arrs["feasible"].astype(bool)
        meta = dict(meta or {})
        meta["format_version"] = FORMAT_VERSION
        mj = json.dumps(meta, sort_keys=True)
        return cls(arrs, meta, content_hash(arrs, mj))

    def to_bytes(self) -> bytes:
        """The file content (for a ground queryable serving LUTs by hash)."""
        mj = json.dumps(self.meta, sort_keys=True)
        buf = io.BytesIO()
        np.savez(buf, meta_json=np.array(mj), content_hash=np.array(self.hash), **self.arrays)
        return buf.getvalue()

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_bytes(self.to_bytes())
        tmp.replace(path)
        return path

    # ---- lookup ---------------------------------------------------------------------------
    def distances(self, q_WT0: np.ndarray, w_T0: np.ndarray) -> np.ndarray:
        """Normalised distance (N,) from the query to every entry (see module docstring)."""
        q = canonical_quat(q_WT0)
        dots = np.clip(np.abs(self.arrays["q_WT0"] @ q), 0.0, 1.0)
        ang = 2.0 * np.arccos(dots)
        t_f = float(self.arrays["t_f_s"])
        dw = np.linalg.norm(self.arrays["w_T0"] - np.asarray(w_T0, dtype=float)[None, :], axis=1)
        return np.sqrt(ang**2 + (t_f * dw) ** 2)

    def start_offset_m(self, p_WC0_rel: np.ndarray) -> float:
        """Distance [m] between a Chaser start (relative to the Target CoM, in W) and the LUT's."""
        return float(np.linalg.norm(np.asarray(self.arrays["p_WC0_rel"], float) - np.asarray(p_WC0_rel, float)))

    def nearest(self, q_WT0: np.ndarray, w_T0: np.ndarray) -> int:
        """Index of the nearest feasible entry; -1 when the table has none."""
        d = self.distances(q_WT0, w_T0)
        d = np.where(self.arrays["feasible"], d, np.inf)
        if len(d) == 0 or not np.isfinite(d.min()):
            return -1
        return int(np.argmin(d))

    def _state_distances(self, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(K, N) normalised distance of K query states to every entry's approach-start state."""
        qs = canonical_quat(q)
        dots = np.clip(np.abs(qs @ self.arrays["q_WT_start"].T), 0.0, 1.0)
        ang = 2.0 * np.arccos(dots)
        t_f = float(self.arrays["t_f_s"])
        dw = np.linalg.norm(w[:, None, :] - self.arrays["w_T_start"][None, :, :], axis=2)
        return np.sqrt(ang**2 + (t_f * dw) ** 2)

    @property
    def n_states(self) -> int:
        """Number of sampled Target states (rows are states x delays)."""
        return int(len(np.unique(self.arrays["entry"])))

    def candidates(
        self, q_WT0: np.ndarray, w_T0: np.ndarray, J_T: np.ndarray, delays: list[float], max_distance: float = 0.5
    ) -> dict[str, np.ndarray]:
        """Per candidate delay: the nearest feasible row by approach-start state, its distance,
        its stored cost, and whether the match is close (distance <= max_distance, ~rad)."""
        from flight.planning.target_motion import propagate_fast

        t = np.asarray(delays, dtype=float)
        order = np.argsort(t)
        qd, wd = propagate_fast(q_WT0, w_T0, J_T, t[order])
        D = np.empty((len(t), self.n_entries))
        D[order] = self._state_distances(qd, wd)
        D[:, ~self.arrays["feasible"]] = np.inf
        j = np.argmin(D, axis=1)
        dist = D[np.arange(len(t)), j]
        return {"row": j, "dist": dist, "cost": self.arrays["cost"][j], "close": dist <= max_distance}

    def warm_row(self, i: int, delay: float, distance: float) -> WarmStart:
        return WarmStart(
            delay, self.arrays["P_free_rel"][i].copy(), self.hash, distance, self.arrays["bc_rel"][i].copy()
        )

    def warm_start(
        self,
        q_WT0: np.ndarray,
        w_T0: np.ndarray,
        J_T: np.ndarray | None = None,
        delays: list[float] | None = None,
        max_distance: float = 0.5,
    ) -> WarmStart | None:
        """A single warm start (delay + guess); None when the table has no usable row.

        With J_T and the candidate delays: among delays whose nearest row is a close match the
        one with the cheapest stored solution, else the closest match. Without them: the row
        nearest in initial state, at its own delay. (The planner's `lut=` path is preferred:
        it also weighs the minimum-energy bound of every delay.)
        """
        if self.n_entries == 0 or not self.arrays["feasible"].any():
            return None
        if J_T is None or not delays:
            i = self.nearest(q_WT0, w_T0)
            d = float(self.distances(q_WT0, w_T0)[i])
            return self.warm_row(i, float(self.arrays["delay_s"][i]), d)
        c = self.candidates(q_WT0, w_T0, J_T, delays, max_distance)
        if c["close"].any():
            k = int(np.argmin(np.where(c["close"], c["cost"], np.inf)))
        else:
            k = int(np.argmin(c["dist"]))
        return self.warm_row(int(c["row"][k]), float(delays[k]), float(c["dist"][k]))

    def check_scenario(self, J_T: np.ndarray, t_f_s: float, n_free: int, degree: int) -> None:
        """Refuse a table built for another inertia (up to scale), approach time or spline."""
        Jl = np.asarray(self.arrays["J_T"], dtype=float)
        Jq = np.asarray(J_T, dtype=float)
        if not np.allclose(Jl / np.trace(Jl), Jq / np.trace(Jq), rtol=1e-6, atol=1e-9):
            raise LutError("LUT was built for another Target inertia (compared up to scale)")
        if abs(float(self.arrays["t_f_s"]) - t_f_s) > 1e-9:
            raise LutError(f"LUT t_f = {float(self.arrays['t_f_s'])} s, planner t_f = {t_f_s} s")
        if int(self.arrays["n_free"]) != n_free or int(self.arrays["degree"]) != degree:
            raise LutError(
                f"LUT spline (n_free={int(self.arrays['n_free'])}, degree={int(self.arrays['degree'])}) "
                f"!= planner spline (n_free={n_free}, degree={degree})"
            )


def load_lut(path: str | Path, expected_hash: str | None = None) -> Lut:
    """Read a LUT file; refuse a format version or content hash that does not match (naming both)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LutError(f"LUT file {path} not found") from None
    except OSError as exc:
        raise LutError(f"LUT file {path} unreadable: {exc}") from None
    return lut_from_bytes(data, expected_hash, str(path))


def lut_from_bytes(data: bytes, expected_hash: str | None = None, name: str = "LUT bytes") -> Lut:
    """Decode LUT file content (from disk or a ground reply) with the same refusals as `load_lut`."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            files = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise LutError(f"LUT {name} unreadable: {exc}") from None
    if "meta_json" not in files or "content_hash" not in files:
        raise LutError(f"LUT {name} lacks meta_json/content_hash: not a LUT")
    mj = str(files.pop("meta_json"))
    recorded = str(files.pop("content_hash"))
    meta = json.loads(mj)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise LutError(f"LUT {name}: format_version {version} in the file, this planner reads {FORMAT_VERSION}")
    arrays = {k: files[k] for k in ARRAY_KEYS if k in files}
    missing = [k for k in ARRAY_KEYS if k not in arrays]
    if missing:
        raise LutError(f"LUT {name}: arrays missing {missing}")
    actual = content_hash(arrays, mj)
    if actual != recorded:
        raise LutError(f"LUT {name}: content hash {actual} does not match the recorded hash {recorded}")
    if expected_hash is not None and actual != expected_hash:
        raise LutError(f"LUT {name}: content hash {actual}, expected {expected_hash}")
    return Lut(arrays, meta, actual)
