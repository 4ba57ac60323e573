"""The bundled logs: seeded valve-bench, step and free-piston runs from the simulation plant.

``generate_datasets`` writes, with the file contract of docs/design.md §3.1:

- ``bench_01``: blocked piston at mid-stroke, 5 kHz, ≈4 s. Each valve in turn at command
  levels across its range (fill and vent cycles), then slow ramps of one valve against the other
  held half open, then a PRBS on both valves around the pressure where they balance, near P_set.
  Chamber 2 gets the same kinds of excitation in another order and with another PRBS.
- ``bench_02``: blocked piston, 5 kHz, ≈3 s of random multi-level steps of all four valves (held
  40–160 ms): a held-out run for validation.
- ``step_01``: blocked piston, 5 kHz, 0.3 s: the chamber-1 supply valve stepped from 0 to 6 V at
  P_set (Fig. 4: the ≈10 ms delay from command to pressure).
- ``free_01``: free piston, 1 kHz: one back-and-forth scan under the simple cascade; x_m logged.
- ``stage_01``: free piston, 1 kHz, ≈5.9 s: scans of ±30 mm at 0.05, 0.12 and 0.25 m/s under the
  simple cascade with a 1.5 V push-pull dither on the valve commands sweeping 5 → 150 Hz
  (:func:`pneuid.sim.excite.stage_excitation`): the training run of ``pneuid fit-stage``.
- ``stage_02``: free piston, 1 kHz, ≈2.8 s: scans of ±20 mm at 0.08 and 0.18 m/s under a random-phase
  multisine dither of 5–150 Hz: the held-out run of ``pneuid fit-stage``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from pneuid.config import VALVE_NAMES, PlantConfig
from pneuid.io import write_text
from pneuid.sim.simulator import simulate, simulate_commands

BENCH_TS = 2.0e-4
"""Sample time of the bench logs (5 kHz) [s]; the plant keeps its 10 kHz integration step."""


def default_dataset_dir() -> Path:
    """The repository's ``datasets/`` folder (beside the package)."""
    return Path(__file__).resolve().parents[2] / "datasets"


def bench_plant(plant: PlantConfig | None = None) -> PlantConfig:
    """The plant logged at 5 kHz with 2 RK4 sub-steps per sample (10 kHz integration)."""
    return (plant or PlantConfig()).with_changes(timing={"ts_s": BENCH_TS, "substeps": 2})


def _segments(segs: list[tuple[float, float, float]], ts: float) -> np.ndarray:
    """(u_in, u_out, duration) segments → (N, 2) commands at sample time ts."""
    parts = [np.tile([ui, uo], (int(round(d / ts)), 1)) for ui, uo, d in segs]
    return np.vstack(parts)


def _ramp(n: int, lo: float, hi: float) -> np.ndarray:
    return np.linspace(lo, hi, n)


def chamber_excitation(rng: np.random.Generator, ts: float, order: int) -> np.ndarray:
    """Commands (N, 2) = (u_in, u_out) exciting one chamber's two valves across their range."""
    levels = [2.0, 2.5, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0]
    if order:
        levels = levels[::-1]
    steps = _segments([seg for lv in levels for seg in ((lv, 0.0, 0.12), (0.0, lv, 0.12))], ts)
    n = int(round(0.5 / ts))
    ramp_in = np.c_[_ramp(n, 0.0, 10.0), np.full(n, 5.0)]
    ramp_out = np.c_[np.full(n, 5.0), _ramp(n, 0.0, 10.0)]
    ramps = np.vstack([ramp_in, ramp_out] if order == 0 else [ramp_out, ramp_in])
    # PRBS: each valve switches between two levels, held 5–25 ms.
    n_prbs = int(round(1.0 / ts))
    prbs = np.empty((n_prbs, 2))
    for j in range(2):
        k = 0
        while k < n_prbs:
            hold = int(rng.integers(int(0.005 / ts), int(0.025 / ts)))
            prbs[k:k + hold, j] = 4.0 + 1.5 * rng.choice([-1.0, 1.0])
            k += hold
    return np.vstack([steps, ramps, prbs])


def bench_01_commands(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c1 = chamber_excitation(rng, BENCH_TS, 0)
    c2 = chamber_excitation(rng, BENCH_TS, 1)
    n = max(len(c1), len(c2))
    pad = lambda c: np.vstack([c, np.zeros((n - len(c), 2))])  # noqa: E731
    c1, c2 = pad(c1), pad(c2)
    return np.c_[c1, c2]


def bench_02_commands(seed: int, duration_s: float = 3.0) -> np.ndarray:
    rng = np.random.default_rng(seed + 1)
    n = int(round(duration_s / BENCH_TS))
    u = np.zeros((n, 4))
    for j in range(4):
        k = 0
        while k < n:
            hold = int(rng.integers(int(0.04 / BENCH_TS), int(0.16 / BENCH_TS)))
            # A valve is closed half the time, else at a random level above cracking.
            u[k:k + hold, j] = 0.0 if rng.random() < 0.5 else rng.uniform(1.8, 10.0)
            k += hold
    return u


def step_01_commands() -> np.ndarray:
    n = int(round(0.3 / BENCH_TS))
    u = np.zeros((n, 4))
    u[int(round(0.05 / BENCH_TS)):, 0] = 6.0
    return u


def _round_frame(run):  # noqa: ANN001, ANN202
    # Round to the sensors' real resolution so the files stay small: 0.1 Pa, 0.1 mV, 0.1 µm.
    df = run.data
    for c in ("p1_Pa", "p2_Pa"):
        df[c] = df[c].round(1)
    for c in ("u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V"):
        df[c] = df[c].round(4)
    if "x_m" in df:
        df["x_m"] = df["x_m"].round(7)
    df["time_s"] = np.arange(len(df)) * round(float(df["time_s"].iloc[1] - df["time_s"].iloc[0]), 12)
    return run


RUNS = ("bench_01", "bench_02", "step_01", "free_01", "stage_01", "stage_02")
"""The runs :func:`generate_datasets` writes (each ``NAME.csv`` with its sidecar ``NAME.toml``)."""
GENERATED_BY = "pneuid datasets generate"
"""The ``[notes] generated_by`` of every generated run's sidecar: what marks a run as generated."""
_README_HEAD = "# Bundled logged runs\n\nMade by `pneuid datasets generate`"


def dataset_files(target: str | Path) -> list[Path]:
    """Every file :func:`generate_datasets` writes into ``target``."""
    target = Path(target)
    return [target / f"{n}.{ext}" for n in RUNS for ext in ("csv", "toml")] + [target / "true_plant.toml",
                                                                                 target / "README.md"]


def _generated(path: Path, plant: PlantConfig) -> bool:
    """``path`` (one of :func:`dataset_files`) was written by :func:`generate_datasets` (or equals what it writes)."""
    from pneuid.io import read_toml

    def run_sidecar(p: Path) -> bool:
        try:
            return read_toml(p).get("notes", {}).get("generated_by") == GENERATED_BY
        except Exception:  # noqa: BLE001 - unreadable or not TOML: not ours
            return False

    if path.name == "README.md":
        try:
            return path.read_text(encoding="utf-8").startswith(_README_HEAD)
        except (OSError, UnicodeDecodeError):
            return False
    if path.name == "true_plant.toml":
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            mine = plant.save(Path(tmp) / "true_plant.toml").read_bytes()
        try:
            return path.read_bytes() == mine or _generated(path.with_name("README.md"), plant)
        except OSError:
            return False
    return run_sidecar(path.with_suffix(".toml"))  # a run's CSV is ours when its sidecar is


def foreign_files(target: str | Path, plant: PlantConfig | None = None) -> list[Path]:
    """The files in ``target`` that :func:`generate_datasets` would replace but did not write."""
    base = plant or PlantConfig()
    return [p for p in dataset_files(target) if (p.exists() or p.is_symlink()) and not _generated(p, base)]


def generate_datasets(target: str | Path, seed: int = 2026, plant: PlantConfig | None = None,
                      force: bool = False) -> list[tuple[Path, int]]:
    """Simulate and write the bundled runs into ``target``; returns (csv path, samples) per run.

    Parameters
    ----------
    target : str or Path
        The folder; created if missing.
    seed : int
        Seed of the excitation and of the sensor noise.
    plant : PlantConfig, optional
        The simulation plant (default: the built-in one).
    force : bool
        Replace files of the same names that this function did not write (a user's own runs).

    Raises
    ------
    InputError
        ``target`` holds a file of one of the runs' names that was not generated (unless ``force``);
        checked before any run is simulated.  The set is written together
        (:func:`pneuid.io.output_set`): a failure leaves the previous files as they were.
    """
    from pneuid.data import save_run
    from pneuid.errors import InputError
    from pneuid.io import output_set
    from pneuid.sim.excite import ExcitedCascade, stage_excitation
    from pneuid.sim.controllers import SimpleCascade
    from pneuid.trajectory import scan_trajectory

    target = Path(target)
    base = plant or PlantConfig()
    foreign = [] if force else foreign_files(target, base)
    if foreign:
        names = ", ".join(p.name for p in foreign[:4]) + (", …" if len(foreign) > 4 else "")
        raise InputError(target, None, f"holds files that pneuid datasets generate did not write ({names}); "
                                       "refusing to replace them (choose another folder, or --force)")
    bp = bench_plant(base)
    written = []
    runs = {
        "bench_01": simulate_commands(bench_01_commands(seed), bp, blocked=True, p0_Pa=(base.p_ambient,) * 2, seed=seed),
        "bench_02": simulate_commands(bench_02_commands(seed), bp, blocked=True, p0_Pa=(base.p_set,) * 2, seed=seed + 2),
        "step_01": simulate_commands(step_01_commands(), bp, blocked=True, p0_Pa=(base.p_set,) * 2, seed=seed + 3),
    }
    traj = scan_trajectory(ts=base.timing.ts_s)
    runs["free_01"] = simulate(SimpleCascade(), traj.to_frame(), base, seed=seed + 4, x0_m=float(traj.position[0]))
    for k, (name, kind) in enumerate((("stage_01", "train"), ("stage_02", "validate"))):
        ext = stage_excitation(kind, seed=seed + 5 + k, ts=base.timing.ts_s)
        runs[name] = simulate(ExcitedCascade(), ext, base, seed=seed + 5 + k, x0_m=float(ext["x_ref_m"].iloc[0]))
    with output_set(target) as new:  # the whole set together, or the previous files untouched
        for name, res in runs.items():
            run = _round_frame(res.to_run())
            run = dataclasses.replace(run, meta=dataclasses.replace(run.meta, notes={
                "generated_by": GENERATED_BY, "seed": seed, "run": name,
                "plant": "pneuid default simulation plant (datasets/README.md lists its parameters)"}))
            path = new.path(f"{name}.csv")
            save_run(run, None, path)
            written.append((path, len(run.data)))
        base.save(new.path("true_plant.toml"))
        write_text(new.path("README.md"), datasets_readme(base, seed, written))
    return [(new.final(p), n) for p, n in written]


def datasets_readme(cfg: PlantConfig, seed: int, written: list[tuple[Path, int]]) -> str:
    """The text of ``datasets/README.md``: how each run was made and the true plant parameters."""
    doc = (__doc__ or "").split("\n\n", 1)[1].strip()
    lines = [
        "# Bundled logged runs",
        "",
        "Made by `pneuid datasets generate` (seed %d) from pneuid's simulation plant; regenerate them with the" % seed,
        "same command, the result is identical. Each run is a CSV with a TOML sidecar (the contract of",
        "docs/design.md §3.1: SI units, absolute pressures, uniform sampling). The plant that made them is",
        "`true_plant.toml` (load it with `pneuid.config.load_plant`): later tests check recovered parameters",
        "against it.",
        "",
        doc,
        "",
        "| file | samples | size |",
        "|---|---|---|",
    ]
    for path, n in written:
        lines.append(f"| `{path.name}` | {n} | {path.stat().st_size / 1e6:.2f} MB |")
    g, c, t, s = cfg.geometry, cfg.conditions, cfg.timing, cfg.sensors
    lines += [
        "",
        "## True plant parameters",
        "",
        f"- supply P_s = {cfg.p_supply:.0f} Pa abs, ambient {cfg.p_ambient:.0f} Pa, P_set = {cfg.p_set:.0f} Pa abs "
        f"(the paper's values read as {c.paper_pressures_are}), T = {c.temperature_K} K, polytropic index n = {c.polytropic_n}",
        f"- piston area A = {g.area_m2:.4e} m² (bore {g.bore_m * 1e3:.0f} mm, through rod {g.rod_m * 1e3:.0f} mm), "
        f"stroke {g.stroke_m * 1e3:.0f} mm, dead volume V0 = {g.dead_volume_m3:.1e} m³, M = {g.mass_kg} kg",
        f"- valve pure delay τ_d = {t.valve_delay_s * 1e3:.1f} ms; delay + mean lag = {cfg.total_delay_s * 1e3:.2f} ms",
        f"- pressure sensors: noise {s.pressure_noise_Pa:.0f} Pa rms, bias {s.pressure_bias_Pa[0]:+.0f} / "
        f"{s.pressure_bias_Pa[1]:+.0f} Pa, lag {s.pressure_lag_s * 1e3:.1f} ms; encoder {s.encoder_resolution_m * 1e6:.1f} µm",
        "",
        "| valve | C_max [m³/(s·Pa)] | u_crack [V] | u_sat [V] | progressivity κ | b = b0 − b1·s | lag [ms] |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, v in zip(VALVE_NAMES, cfg.valves):
        lines.append(f"| {name} | {v.c_max_m3_s_Pa:.3e} | {v.u_crack_V:.2f} | {v.u_sat_V:.2f} | {v.progressivity:.2f} | "
                     f"{v.b0:.2f} − {v.b1:.2f}·s | {v.lag_s * 1e3:.2f} |")
    lines += [
        "",
        "Flow law (ISO 6358): ṁ = C_max·s·ρ0·P_up·√(T0/T)·Φ(P_down/P_up; b), opening s = (1 − κ)λ + κλ² with",
        "λ = clip((u − u_crack)/(u_sat − u_crack), 0, 1). `pneuid.models.plant.true_valve_flow` evaluates it.",
        "",
    ]
    return "\n".join(lines)
