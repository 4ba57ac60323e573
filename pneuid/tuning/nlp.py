"""The tuner's NLP scaffolding: decision variables and constraints, the IPOPT problem, and the multistart.

The method is described in :mod:`pneuid.tuning.tuner`; the two NLPs that use this are
:mod:`pneuid.tuning.pressure` and :mod:`pneuid.tuning.position`.
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import scipy.stats

from pneuid.errors import SolverError
from pneuid.control.blocks import CX
from pneuid.runtime.workers import can_fork, fork_pool, start_process, stop_pool, stop_process
from pneuid.tuning.model import DesignModel

if TYPE_CHECKING:
    from pneuid.tuning.verify import _Targets


TAU = 2.0 * math.pi
IPOPT_OPTIONS = {
    "expand": True,  # the NLP is built in MX from mapped SX functions (fast to build), then expanded to SX (fast to evaluate)
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 120,  # a start still far from converged by then rarely wins; the verification judges what it returns
    "ipopt.max_cpu_time": 20.0,
    "ipopt.tol": 1e-7,
    "ipopt.acceptable_tol": 1e-6,
    "ipopt.constr_viol_tol": 1e-8,
    "ipopt.mu_strategy": "adaptive",
}
FREE_PREDICTOR_OPTIONS = {"ipopt.mu_oracle": "probing"}
"""Added to IPOPT_OPTIONS for the pressure NLP whose predictor K and ε are free: the barrier parameter from Mehrotra's
probing (one extra back-solve per iteration) rather than the quality function (several).  Measured on
the bench_01 valve: fewer iterations and exchange re-solves for that NLP; the NLPs with a fixed predictor
and the position NLP converge no faster with it."""
GRID_PER_DECADE = 40
BW_GRID = np.concatenate([np.geomspace(0.02, 0.5, 12, endpoint=False), np.linspace(0.5, 0.99, 13)])
"""Relative frequencies c_j below a bandwidth variable where the bandwidth condition must not yet hold."""
ABOVE_POINTS = np.linspace(0.0, 1.0, 24)
"""Positions u_j of the frequencies between 1.15·ω_c and the top of the grid (log-spaced) where
|L| < 1 must hold (a single crossover); they move with the crossover variable ω_c."""
NYQUIST_FRACTION = 0.995
"""The design grid ends this close below the Nyquist frequency π/T_s (at π/T_s a prewarped Tustin
block's tan(ωT_s/2) is infinite)."""
SLACK_WEIGHT = 1.0e3
LEAD_POLE_MAX = 0.5
"""A lead's pole stays below this fraction of the Nyquist frequency (the continuous design must survive Tustin at T_s)."""
GM_ASPECT = 0.3
"""Imaginary/real semi-axis ratio of the gain-margin ellipse (a flat ellipse is less conservative than a disc;
the exchange step catches a crossing that slips between grid points)."""
N_EXCHANGE = 3
"""Parametric frequencies per loop where the verification's worst points are added (exchange method)."""
MAX_EXCHANGE = 2
"""Re-solves per start with new exchange points."""
EXCHANGE_BATCH = 2
"""Open first-round optima re-solved together in the exchange phase (in parallel where there are cores)."""
PROMISING_VIOLATION = 5.0
"""A first-round result with a larger normalised shortfall (see ``_violation``) is not worth exchange rounds."""
SAME_OPTIMUM_REL = 0.003
"""Two first-round scores closer than this (relative) are taken as the same local optimum."""
EXCHANGE_DB = 0.05
"""A margin short of its target by more than this [dB] adds its frequency as an exchange point."""


def _hz(w: float) -> float:
    return float(w) / TAU if w is not None and math.isfinite(w) else float("nan")


def _db(x: float) -> float:
    return 20.0 * math.log10(x) if x > 0 and math.isfinite(x) else (math.inf if x == math.inf or x == 0 else math.nan)


def _halton_point(i: int, dim: int) -> list[float]:
    """Deterministic low-discrepancy point i ≥ 1 in [0, 1)^dim (unscrambled Halton); point 0 is the centre.

    The unscrambled sequence's point 0 is the origin, a corner of the box: the centre replaces it.
    """
    if i == 0:
        return [0.5] * dim
    h = scipy.stats.qmc.Halton(d=dim, scramble=False)
    h.fast_forward(i)
    return [float(u) for u in h.random(1)[0]]


# ====================================================================== variables and constraints
class _Vars:
    """Decision variables with bounds, by name."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.syms: list[ca.MX] = []
        self.lb: list[float] = []
        self.ub: list[float] = []

    def add(self, name: str, lb: float, ub: float) -> ca.MX:
        s = ca.MX.sym(name)
        self.names.append(name)
        self.syms.append(s)
        self.lb.append(float(lb))
        self.ub.append(float(ub))
        return s

    @property
    def x(self) -> ca.MX:
        return ca.vertcat(*self.syms)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def vector(self, values: dict[str, float]) -> np.ndarray:
        x = np.array([values.get(n, 0.5 * (lo + hi)) for n, lo, hi in zip(self.names, self.lb, self.ub)])
        return np.clip(x, np.array(self.lb) + 1e-9, np.array(self.ub) - 1e-9)

    def values(self, x: Any) -> dict[str, float]:
        x = np.asarray(x, dtype=float).ravel()
        return {n: float(v) for n, v in zip(self.names, x)}


class _Cons:
    """Constraints g with bounds and a family label per entry (for diagnostics)."""

    def __init__(self) -> None:
        self.g: list[Any] = []
        self.lb: list[float] = []
        self.ub: list[float] = []
        self.family: list[str] = []

    def _add(self, e: Any, lo: float, hi: float, fam: str) -> None:
        n = int(e.numel()) if hasattr(e, "numel") else 1
        self.g.append(e)
        self.lb += [lo] * n
        self.ub += [hi] * n
        self.family += [fam] * n

    def eq(self, e: Any, fam: str) -> None:
        self._add(e, 0.0, 0.0, fam)

    def ge(self, e: Any, fam: str, lo: float = 0.0) -> None:
        self._add(e, lo, math.inf, fam)

    def le(self, e: Any, fam: str, hi: float = 0.0) -> None:
        self._add(e, -math.inf, hi, fam)


def _gm_disc(gm_db: Any) -> tuple[Any, Any]:
    """Centre and semi-axis of the ellipse whose real axis is the segment [−1, −1/GM]."""
    inv = ca.exp(-gm_db * (math.log(10.0) / 20.0)) if not isinstance(gm_db, (int, float)) else 10.0 ** (-gm_db / 20.0)
    return -(1.0 + inv) / 2.0, (1.0 - inv) / 2.0


def _lead_pole_log(ln_f: Any, phase: Any) -> Any:
    """ln of the lead's pole frequency f_c·√α [Hz], √α = (1 + sin φ)/cos φ."""
    return ln_f + ca.log((1.0 + ca.sin(phase)) / ca.cos(phase))


def _scaled(expr: Any, L: CX) -> Any:
    """expr/(1 + |L|²): the same sign, O(1) even where |L| is huge (low frequencies)."""
    return expr / (1.0 + L.abs2())


def _above(lwc: Any, w_top: float) -> Any:
    """Row of frequencies log-spaced from 1.15·ω_c to ``w_top`` (ω_c = e^{lwc} symbolic): the single-crossover points.

    On the unit circle the response above the Nyquist frequency folds back, so fixed multiples of
    ω_c would land below it; these points stay between the crossover and ``w_top``.
    """
    lo = lwc + math.log(1.15)
    return ca.exp(lo + ca.DM(ABOVE_POINTS).T * (math.log(w_top) - lo))


def _design_grid(lo: float, hi: float) -> np.ndarray:
    n = int(math.ceil(GRID_PER_DECADE * math.log10(hi / lo))) + 1
    return np.geomspace(lo, hi, n)


# ====================================================================== NLP machinery
def _mode_band(model: DesignModel) -> np.ndarray:
    """Dense frequencies around the structural mode (a lightly damped peak a log grid would step over)."""
    m = model.mech
    if not m.mode_enabled:
        return np.zeros(0)
    w_hi = 0.98 * math.pi / model.ts_s
    wm = TAU * m.mode_hz
    step = max(min(m.mode_zeta, 0.05) / 3.0, 0.002)
    n = int(math.ceil(math.log(1.6 / 0.6) / step))
    band = wm * np.exp(np.linspace(math.log(0.6), math.log(1.6), n))
    return band[band < w_hi]


class _Problem:
    """Decision variables, constraints and parametric exchange frequencies of one NLP, solved by IPOPT."""

    def __init__(self, name: str, elastic: bool) -> None:
        self.name = name
        self.elastic = elastic
        self.v = _Vars()
        self.c = _Cons()
        self.p_syms: list[ca.MX] = []
        self.p_groups: dict[str, list[int]] = {}
        self.slacks: list[Any] = []

    def slack(self, name: str, hi: float) -> Any:
        """A non-negative slack in elastic mode (0.0 otherwise)."""
        if not self.elastic:
            return 0.0
        s = self.v.add(name, 0.0, hi)
        self.slacks.append(s)
        return s

    def params(self, group: str, n: int) -> list[ca.MX]:
        """``n`` parametric frequencies [rad/s] (exchange points) of ``group``."""
        syms = [ca.MX.sym(f"{group}_w{k}") for k in range(n)]
        self.p_groups[group] = list(range(len(self.p_syms), len(self.p_syms) + n))
        self.p_syms += syms
        return syms

    def build(self, objective: Any, options: dict[str, Any] | None = None) -> None:
        """The IPOPT solver of min ``objective`` (plus the slack penalty), with IPOPT_OPTIONS updated by ``options``."""
        f = objective + SLACK_WEIGHT * sum(s * s for s in self.slacks)
        self.nlp = {"x": self.v.x, "f": f, "g": ca.vertcat(*self.c.g), "p": ca.vertcat(*self.p_syms)}
        self.solver = ca.nlpsol(self.name, "ipopt", self.nlp, {**IPOPT_OPTIONS, **(options or {})})

    def p_default(self, w: float) -> np.ndarray:
        return np.full(len(self.p_syms), float(w))

    def solve(self, x0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray | None, str]:
        from pneuid.errors import interruptible

        try:
            # CasADi reports Ctrl-C as a failed solve ("NonIpopt_Exception_Thrown"): make it an interrupt.
            with interruptible():
                sol = self.solver(x0=x0, p=p, lbx=self.v.lb, ubx=self.v.ub, lbg=self.c.lb, ubg=self.c.ub)
        except RuntimeError as exc:  # an evaluation error (NaN) aborts the solve
            return None, f"error: {exc}"
        x = np.asarray(sol["x"]).ravel()
        if not np.all(np.isfinite(x)):
            return None, "non-finite solution"
        self.last_g = np.asarray(sol["g"]).ravel()
        self.last_lam = np.asarray(sol["lam_g"]).ravel()
        return x, str(self.solver.stats().get("return_status", "unknown"))

    def active(self) -> list[str]:
        """Constraint families with a non-zero multiplier at the last solution (what limits the objective)."""
        lam = getattr(self, "last_lam", None)
        if lam is None:
            return []
        scale = max(float(np.max(np.abs(lam), initial=0.0)), 1e-12)
        fams: dict[str, int] = {}
        for fam, l, lo, hi in zip(self.c.family, lam, self.c.lb, self.c.ub):
            if lo == hi:
                continue  # equalities define the variables (crossovers, bandwidths)
            if abs(l) > 1e-6 * scale:
                fams[fam] = fams.get(fam, 0) + 1
        return [f"{k} ({n})" if n > 1 else k for k, n in fams.items()]

    def at_bounds(self, x: np.ndarray) -> list[str]:
        """Names of the (non-slack) variables that sit on a bound."""
        out = []
        for n, v, lo, hi in zip(self.v.names, x, self.v.lb, self.v.ub):
            if n.startswith("s_"):
                continue
            tol = 1e-6 * max(1.0, hi - lo)
            if v <= lo + tol:
                out.append(f"{n} (lower)")
            elif v >= hi - tol:
                out.append(f"{n} (upper)")
        return out

    def nyquist(self, L: CX, t: _Targets, fam: str, s_gm: Any, s_ms: Any, aspect: float = 0.0) -> None:
        """Sensitivity-peak and gain-margin conditions on one value L(jω).

        ``aspect`` is the gain-margin ellipse's height/width (default :data:`GM_ASPECT`); the
        exchange points use a disc (1.0), which still holds when the crossing moves a little.
        """
        aspect = aspect or GM_ASPECT
        if t.ms is not None:
            ms_db = t.ms + 3.0 * s_ms
            m2 = ca.exp(-ms_db * (math.log(10.0) / 10.0)) if self.elastic else 10.0 ** (-t.ms / 10.0)
            self.c.ge(_scaled((L + 1.0).abs2() - m2, L), f"sensitivity{fam}")
        if t.gm is not None:
            gc, gr = _gm_disc(t.gm - 3.0 * s_gm if self.elastic else t.gm)
            d = L - gc
            self.c.ge(_scaled(d.re * d.re + d.im * d.im / (aspect * aspect) - gr * gr, L), f"gain_margin{fam}")


def _update_params(p: np.ndarray, idx: list[int], new: list[float], cursor: dict[str, int], group: str) -> bool:
    """Write new exchange frequencies into p (round robin over the group's slots); True if anything changed."""
    changed = False
    for w in new:
        if any(abs(p[i] - w) <= 1e-6 * w for i in idx):
            continue
        k = cursor.get(group, 0)
        p[idx[k % len(idx)]] = w
        cursor[group] = k + 1
        changed = True
    return changed


@dataclass
class _Candidate:
    decoded: Any
    reached: dict[str, Any]
    status: str
    score: float
    violation: float
    at_bounds: list[str]
    rounds: int
    active: list[str] = field(default_factory=list)


# ====================================================================== multistart
def _mapped(f: ca.Function, q: Any) -> Callable[[Any], dict[str, CX]]:
    """ω (a number, an array, or a CasADi row/scalar) ↦ {"L": CX, "T": CX} of column vectors, by ``f.map``."""

    def fn(w: Any) -> dict[str, CX]:
        if isinstance(w, (list, tuple)):
            w = ca.horzcat(*w)
        elif isinstance(w, np.ndarray):
            w = ca.DM(w.reshape(1, -1))
        n = int(w.numel()) if hasattr(w, "numel") else 1
        w = ca.reshape(w, 1, n)
        out = f.map(n)(ca.repmat(q, 1, n), w)
        return {"L": CX(out[0].T, out[1].T), "T": CX(out[2].T, out[3].T)}

    return fn


def _crossover_near(L: Callable[[np.ndarray], np.ndarray], model: DesignModel, w0: float) -> float:
    """The gain crossover of the sampled loop L(z) nearest ``w0`` [rad/s] (``w0`` when |L| does not cross 1 near it)."""
    w_top = 0.99 * NYQUIST_FRACTION * math.pi / model.ts_s
    w = np.geomspace(max(w0 / 4.0, 0.6), min(4.0 * w0, w_top), 240)
    mag = np.abs(L(np.exp(1j * w * model.ts_s)))
    idx = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
    if not idx.size:
        return float(min(max(w0, 0.6), w_top))
    j = idx[np.argmin(np.abs(np.log(w[idx] / w0)))]
    return float(math.sqrt(w[j] * w[j + 1]))


@dataclass
class _Track:
    """The state of one start between exchange rounds."""

    best: _Candidate | None
    x: np.ndarray | None
    p: np.ndarray
    cursor: dict[str, int]
    rounds: int = 0
    open: bool = True
    """The last round found offending frequencies not yet in the NLP (another round may help)."""


def _run_start(problem: _Problem, x0: np.ndarray | None, evaluate: Callable[[Any], tuple[dict[str, Any], float, float, dict[str, list[float]]]],
               rounds: int = MAX_EXCHANGE + 1, track: _Track | None = None) -> _Track:
    """Solve from x0 (or go on with ``track``), verify, and re-solve with the verification's offending frequencies added (exchange)."""
    if track is None:
        track = _Track(None, x0, problem.p_default(problem.w_default), {})  # type: ignore[attr-defined]
    for _ in range(rounds):
        if not track.open or track.x is None:
            break
        x, status = problem.solve(track.x, track.p)
        track.open = False
        if x is None:
            break
        try:
            decoded = problem.decode(x)  # type: ignore[attr-defined]
            reached, viol, score, off = evaluate(decoded)
        except (ValueError, ZeroDivisionError, OverflowError, SolverError):
            break
        cand = _Candidate(decoded, reached, status, score, viol, problem.at_bounds(x), track.rounds, problem.active())
        track.rounds += 1
        best = track.best
        # a later round saw more exchange points: among results within tolerance it is the better verified
        if best is None or cand.violation == 0.0 or cand.violation < best.violation:
            if not (best is not None and best.violation == 0.0 and cand.violation > 0.0):
                track.best = cand
        changed = False
        for group, ws in off.items():
            if ws and group in problem.p_groups:
                changed |= _update_params(track.p, problem.p_groups[group], ws, cursor=track.cursor, group=group)
        track.x, track.open = x, changed
    return track


_FORK_TASK: Callable[[int], Any] | None = None


def _fork_call(i: int) -> Any:
    return _FORK_TASK(i)  # type: ignore[misc]


def _jobs(n: int) -> int:
    """Worker processes for ``n`` independent solves: ``PNEUID_JOBS`` if set, else the usable cores."""
    env = os.environ.get("PNEUID_JOBS", "").strip()
    try:
        want = int(env) if env else len(os.sched_getaffinity(0))
    except (ValueError, AttributeError):
        want = os.cpu_count() or 1
    return max(1, min(want, n))


def _map_starts(task: Callable[[int], Any], n: int, progress: Callable[[int, int], None] | None) -> list[Any]:
    """[task(0), ..., task(n−1)], on forked worker processes when more than one core is usable.

    The starts are independent and deterministic, so the result does not depend on the number of
    workers; the NLP solver and the verification are inherited by ``fork`` (never pickled).
    """
    from pneuid.errors import interruptible

    global _FORK_TASK
    jobs = _jobs(n)
    out: list[Any] = [None] * n
    if jobs <= 1 or not can_fork():
        for i in range(n):
            out[i] = task(i)
            if progress:
                progress(i + 1, n)
        return out
    _FORK_TASK = task
    # A SIGINT seen here (or a worker's) ends as KeyboardInterrupt, whatever the pool made of it.
    with interruptible():
        pool = fork_pool(jobs)
        try:
            futures = {pool.submit(_fork_call, i): i for i in range(n)}
            for done, fut in enumerate(concurrent.futures.as_completed(futures), 1):
                out[futures[fut]] = fut.result()
                if progress:
                    progress(done, n)
        except BaseException:
            # Do not wait for the other workers' solves (up to max_cpu_time each): stop them now.
            stop_pool(pool)
            raise
        else:
            pool.shutdown(wait=True)
        finally:
            _FORK_TASK = None
    return out


class _Background:
    """``task()`` run in a forked process when more than one core is usable (see :func:`_in_background`)."""

    def __init__(self, task: Callable[[], Any]) -> None:
        self.task: Callable[[], Any] | None = task
        self.proc: Any = None
        if _jobs(2) > 1 and can_fork():
            self.conn, there = multiprocessing.get_context("fork").Pipe(duplex=False)
            self.proc = start_process(_background_main, (task, there))
            there.close()
            self.task = None

    def result(self) -> Any:
        """The task's result (computed here when no process was started); its exception is raised here."""
        if self.proc is None:
            task, self.task = self.task, _taken
            return task()  # type: ignore[misc]
        from pneuid.errors import interruptible

        try:
            with interruptible():
                kind, value = self.conn.recv()
        except EOFError:
            raise SolverError(f"a tuning process ended without a result (exit code {self.proc.exitcode})") from None
        finally:
            self.cancel()
        if kind == "error":
            raise value
        return value

    def cancel(self) -> None:
        """Stop the process (if it still runs) and release it."""
        if self.proc is None:
            return
        # terminated, then killed after a second: a solve inside IPOPT is not waited for
        stop_process(self.proc)
        self.conn.close()
        self.proc = None
        self.task = _taken


def _taken() -> Any:
    raise RuntimeError("a background task's result is taken once, and not after cancel()")


def _in_background(task: Callable[[], Any]) -> _Background:
    """Start ``task()`` beside the caller: in a forked process when more than one core is usable.

    For independent work beside a stage (case 2's pressure loops while case 1, whose position gains it
    keeps, is tuned): the cores each stage's serial parts leave idle do the other's work.  With one
    core (or ``PNEUID_JOBS=1``) ``result()`` runs the task itself.  The task is deterministic, so its
    result does not depend on where it ran.
    """
    return _Background(task)


def _background_main(task: Callable[[], Any], conn: Any) -> None:
    # cancel() sends SIGTERM, which ends this process at once (pneuid.runtime.workers); the task's own
    # pool workers end with it (they die with their parent)
    try:
        try:
            out: tuple[str, Any] = ("ok", task())
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting process, which raises it
            out = ("error", exc)
        conn.send(out)
    finally:
        conn.close()
        os._exit(0)  # no atexit handlers or pool shutdowns inherited from the parent


def _open_by_score(tracks: Sequence[_Track]) -> list[int]:
    """Open tracks worth more exchange rounds, best first-round score first, one per distinct local optimum."""
    order = sorted((k for k, t in enumerate(tracks) if t.open and t.best is not None and math.isfinite(t.best.score)
                    and t.best.violation < PROMISING_VIOLATION), key=lambda k: -tracks[k].best.score)  # type: ignore[union-attr]
    out: list[int] = []
    for k in order:
        sc = tracks[k].best.score  # type: ignore[union-attr]
        if all(abs(sc - tracks[j].best.score) > SAME_OPTIMUM_REL * abs(sc) for j in out):  # type: ignore[union-attr]
            out.append(k)
    return out


def _verified_best(tracks: Sequence[_Track]) -> float:
    return max((t.best.score for t in tracks if t.best is not None and t.best.violation == 0.0), default=-math.inf)


def _multistart(nlp: Any, starts: Sequence[Any], evaluate: Any, key: str,
                progress: Callable[[int, int], None] | None) -> tuple[list[_Candidate], list[dict[str, Any]]]:
    """Solve and verify from every start: the candidates that came back and one history entry per start.

    Every start is solved once.  The exchange rounds (re-solves with the verification's offending
    frequencies added) then go on for the open first-round optima, best score first,
    :data:`EXCHANGE_BATCH` at a time, and stop once a verified design scores at least as well as every optimum
    still open: an exchange round only adds constraints, so it cannot raise a start's score above
    its first round's.
    """

    def first(k: int) -> _Track:
        try:
            x0 = nlp.encode(starts[k])
        except (ValueError, ZeroDivisionError, OverflowError):
            x0 = None
        return _run_start(nlp, x0, evaluate, rounds=1)

    tracks = _map_starts(first, len(starts), progress)
    pending = _open_by_score(tracks)
    while pending:
        bar = _verified_best(tracks)
        pending = [k for k in pending if tracks[k].best.score > bar]  # type: ignore[union-attr]
        # a fixed batch, not one per worker: which starts get exchange rounds must not depend on the machine
        batch, pending = pending[:EXCHANGE_BATCH], pending[EXCHANGE_BATCH:]
        if not batch:
            break
        for k, t in zip(batch, _map_starts(lambda j: _run_start(nlp, None, evaluate, MAX_EXCHANGE, tracks[batch[j]]),
                                           len(batch), None)):
            tracks[k] = t
    results = [t.best for t in tracks]
    history = [_history_entry(k, c, key) for k, c in enumerate(results)]
    return [c for c in results if c is not None], history


def _best_compromise(elastic: Any, starts: Sequence[Any], evaluate: Any, cands: list[_Candidate],
                     stage: str) -> _Candidate:
    """No start was feasible: re-solve half of them with elastic (slacked) targets, keep the least violation."""
    chosen = list(starts[: max(2, (len(starts) + 1) // 2)])

    def task(k: int) -> _Candidate | None:
        x0 = elastic.encode(chosen[k])
        x0[[elastic.v.index(n) for n in elastic.v.names if n.startswith("s_")]] = 0.0
        return _run_start(elastic, x0, evaluate).best

    cands = cands + [c for c in _map_starts(task, len(chosen), None) if c is not None]
    if not cands:
        raise SolverError(f"{stage} NLP: no start could be solved ({len(starts)} tried)")
    return min(cands, key=lambda c: (c.violation, -c.score))


_VAR_WORDS = {"ph": "lead phase", "lkp": "k_p", "lwi": "PI zero", "llead": "lead centre", "K": "predictor K",
              "leps": "predictor eps", "lnotch": "notch centre", "depth": "notch depth", "zeta": "notch width",
              "lwc": "crossover", "lw90": "bandwidth", "lwb": "bandwidth", "lt": "worst bandwidth"}


def _limit_notes(c: _Candidate) -> list[str]:
    """What limits the result: variables on a bound and the constraint families with non-zero multipliers."""
    out = []
    for b in c.at_bounds:
        name, side = b.split(" ", 1)
        corner = ""
        head, _, k = name.rpartition("_c")
        if head and k.isdigit():  # a corner's own variable (robust tuning): lwc0_c2 is chamber 1 on corner 2
            name, corner = head, f" on corner {int(k) + 1}"
        base = name if name in _VAR_WORDS else name.rstrip("0123456789")  # lw90 is a name, not lw of chamber 90
        idx = name[len(base):]
        where = f" (chamber {int(idx) + 1})" if idx and base not in ("lw90",) else ""
        out.append(f"{_VAR_WORDS.get(base, base)}{where}{corner} at its {side.strip('()')} bound")
    if c.active:
        out.append("active constraints: " + ", ".join(c.active))
    return out


def _history_entry(k: int, cand: _Candidate | None, key: str) -> dict[str, Any]:
    if cand is None:
        return {"start": k, "status": "failed"}
    return {"start": k, "status": cand.status, key: cand.score, "violation": round(cand.violation, 6),
            "exchange_rounds": cand.rounds}
