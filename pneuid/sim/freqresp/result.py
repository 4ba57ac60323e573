"""The measured frequency responses as a result: :class:`MeasuredFRF` with its figures of merit, files and plots."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pneuid.errors import InputError
from pneuid.io import to_plain
from pneuid.sim.freqresp.crossings import (
    MeasuredBandwidths,
    MeasuredMargins,
    _finite_or_none,
    _unwrapped_deg,
    loop_margins,
    magnitude_crossover_hz,
    phase_crossover_hz,
)
from pneuid.sim.freqresp.plots import ModelMap, plot_position_loop, plot_pressure_loop

__all__ = ["RESPONSES", "CSV_NAME", "JSON_NAME", "FORMAT", "SATURATION_TOL_V", "saturation_warning", "MeasuredFRF"]

RESPONSES: dict[str, str] = {
    "pressure_loop": "f̂/f_ref, f̂ = (P1,m − P2,m)·A (10) [-]",
    "position_open_loop": "L_x = −F_fb/F_ref, position loop broken at the force command [-]",
    "position_closed_loop": "T = −F_fb/F_exc = L_x/(1 + L_x) (= x/x_ref without trajectory feedforward) [-]",
    "sensitivity": "S = F_ref/F_exc = 1/(1 + L_x) [-]",
    "position_plant": "G = X_m/F_ref, pressure loops and stage as seen by C_fb^x [m/N]",
}
"""The measured responses of :class:`MeasuredFRF` and what they are."""

CSV_NAME = "freqresp.csv"
JSON_NAME = "freqresp.json"
FORMAT = "pneuid.freqresp"


SATURATION_TOL_V = 1e-6
"""A command within this of its valve's saturation voltage [V] counts as saturated."""


def saturation_warning(counts: Mapping[str, int], n_samples: int) -> str:
    """One warning line: which valve commands saturated in how many of ``n_samples`` analysed samples."""
    worst = sorted(((k, n) for n, k in counts.items() if k), reverse=True)
    which = ", ".join(f"{n} {100.0 * k / max(n_samples, 1):.2g} %" for k, n in worst)
    return (f"valve commands saturated during the excitation ({which} of {n_samples} analysed samples): "
            "the response measured is that of a saturating loop, not the linear one; lower the amplitude")


@dataclass(eq=False)
class MeasuredFRF:
    """Frequency responses measured on the simulator at the excited lines.

    Attributes
    ----------
    f_hz : numpy.ndarray
        Excited frequencies [Hz].
    pressure_loop, position_open_loop, position_closed_loop, sensitivity, position_plant : numpy.ndarray
        Complex responses at ``f_hz`` (see :data:`RESPONSES`).
    pressure_loop_std, position_open_loop_std, position_closed_loop_std, sensitivity_std, position_plant_std : numpy.ndarray
        Their standard errors (absolute, same unit; σ/|H| is the standard deviation of ln|H| and of
        the phase in rad).
    method : str
        "multisine" or "stepped".
    settings : dict
        How it was measured (lines, amplitude, periods, settling, resolution, seed, ...).
    meta : dict
        What was seen (pressure excursions [Pa], force command peak [N], controller, ...).
    spectra : dict, optional
        Per-period line spectra of the signals ``r``, ``f_ref``, ``f_hat``, ``f_fb``, ``x``
        (shape (P, n_lines) for multisine; not saved).
    source : Path, optional
        The folder :meth:`load` read it from (:meth:`save` refuses to write over those files).
    """

    f_hz: np.ndarray
    pressure_loop: np.ndarray
    pressure_loop_std: np.ndarray
    position_open_loop: np.ndarray
    position_open_loop_std: np.ndarray
    position_closed_loop: np.ndarray
    position_closed_loop_std: np.ndarray
    sensitivity: np.ndarray
    sensitivity_std: np.ndarray
    position_plant: np.ndarray
    position_plant_std: np.ndarray
    method: str = "multisine"
    settings: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    spectra: dict[str, np.ndarray] | None = field(default=None, repr=False)
    source: Path | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ views
    @property
    def omega(self) -> np.ndarray:
        """Excited frequencies ω = 2π f [rad/s]."""
        return 2.0 * np.pi * self.f_hz

    @property
    def frequency(self) -> np.ndarray:
        """Alias of :attr:`omega` (python-control naming)."""
        return self.omega

    def response(self, name: str) -> np.ndarray:
        """The complex response ``name`` (a key of :data:`RESPONSES`)."""
        if name not in RESPONSES:
            raise KeyError(f"unknown response {name!r} (one of {', '.join(RESPONSES)})")
        return getattr(self, name)

    def std(self, name: str) -> np.ndarray:
        """Standard error of the response ``name``."""
        self.response(name)
        return getattr(self, f"{name}_std")

    def magnitude_db(self, name: str) -> np.ndarray:
        """20 log10 |H| [dB] of the response ``name``."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.response(name)))

    def phase_deg(self, name: str) -> np.ndarray:
        """Unwrapped phase [deg]; the loop gain starts in (−360°, 0], the others in (−180°, 180]."""
        return _unwrapped_deg(self.response(name), -360.0 if name == "position_open_loop" else -180.0)

    def to_frd(self, name: str = "pressure_loop") -> Any:
        """The response ``name`` as a ``control.FrequencyResponseData`` (ω in rad/s)."""
        import control

        return control.frd(self.response(name), self.omega, name=name)

    # ------------------------------------------------------------------ figures of merit
    def bandwidths(self) -> MeasuredBandwidths:
        """The −90° phase crossover of f̂/f_ref and the −3 dB bandwidth of the closed position loop."""
        return MeasuredBandwidths(phase_crossover_hz(self.f_hz, self.pressure_loop, -90.0),
                                  magnitude_crossover_hz(self.f_hz, self.position_closed_loop, -20.0 * math.log10(math.sqrt(2.0))))

    def margins(self) -> MeasuredMargins:
        """Gain and phase margins of the position loop L_x (with their crossover frequencies)."""
        return loop_margins(self.f_hz, self.position_open_loop)

    def uncertainty(self, n_draws: int = 200, seed: int = 0) -> dict[str, float | None]:
        """Standard deviations of the bandwidths and margins by Monte Carlo over the line uncertainties.

        Each draw perturbs every line of every response by complex Gaussian noise of its standard
        error (independently) and recomputes :meth:`bandwidths` and :meth:`margins`. This is the
        noise (between-period) part only: the interpolation between lines and the dependence of a
        nonlinear plant on the excitation level are not in it.

        Returns
        -------
        dict
            ``pressure_hz``, ``position_hz``, ``gain_margin_db``, ``phase_crossover_hz``,
            ``phase_margin_deg``, ``gain_crossover_hz`` → standard deviation (None when not finite).
        """
        rng = np.random.default_rng(seed)
        names = ("pressure_loop", "position_open_loop", "position_closed_loop")
        keys = ("pressure_hz", "position_hz", "gain_margin_db", "phase_crossover_hz", "phase_margin_deg", "gain_crossover_hz")
        vals: dict[str, list[float]] = {k: [] for k in keys}
        if not all(np.all(np.isfinite(self.std(n))) for n in names):
            return {k: None for k in keys}
        for _ in range(int(n_draws)):
            pert = {}
            for n in names:
                s = self.std(n) / math.sqrt(2.0)
                pert[n] = self.response(n) + s * (rng.standard_normal(s.size) + 1j * rng.standard_normal(s.size))
            bw_p = phase_crossover_hz(self.f_hz, pert["pressure_loop"])
            bw_x = magnitude_crossover_hz(self.f_hz, pert["position_closed_loop"], -20.0 * math.log10(math.sqrt(2.0)))
            m = loop_margins(self.f_hz, pert["position_open_loop"])
            for k, v in zip(keys, (bw_p, bw_x, m.gain_margin_db, m.phase_crossover_hz, m.phase_margin_deg, m.gain_crossover_hz)):
                vals[k].append(v)
        out: dict[str, float | None] = {}
        for k, v in vals.items():
            a = np.asarray(v, dtype=float)
            a = a[np.isfinite(a)]
            out[k] = _finite_or_none(np.std(a, ddof=1)) if a.size > 2 else None
        return out

    # ------------------------------------------------------------------ output
    def to_frame(self) -> pd.DataFrame:
        """One row per line: ``f_hz``, ``omega_rad_s`` and per response ``<name>_re``, ``_im``,
        ``_mag_db``, ``_phase_deg`` (unwrapped), ``_std`` (standard error, absolute)."""
        cols: dict[str, Any] = {"f_hz": self.f_hz, "omega_rad_s": self.omega}
        for n in RESPONSES:
            H = self.response(n)
            cols[f"{n}_re"] = H.real
            cols[f"{n}_im"] = H.imag
            cols[f"{n}_mag_db"] = self.magnitude_db(n)
            cols[f"{n}_phase_deg"] = self.phase_deg(n)
            cols[f"{n}_std"] = self.std(n)
        return pd.DataFrame(cols)

    def summary(self) -> dict[str, Any]:
        """Bandwidths, margins, their Monte Carlo standard deviations, settings and meta (JSON-friendly)."""
        return {
            "format": FORMAT,
            "method": self.method,
            "responses": RESPONSES,
            "bandwidths": self.bandwidths().as_dict(),
            "margins": self.margins().as_dict(),
            "uncertainty": self.uncertainty(),
            "settings": to_plain(self.settings),
            "meta": to_plain(self.meta),
        }

    def save(self, directory: str | Path) -> dict[str, Path]:
        """Write ``freqresp.csv`` (:meth:`to_frame`) and ``freqresp.json`` (:meth:`summary`) atomically.

        Returns
        -------
        dict
            ``{"csv": path, "json": path}``.
        """
        from pneuid.io import atomic_open, check_outputs, write_json

        d = Path(directory)
        src = [] if self.source is None else [self.source / CSV_NAME, self.source / JSON_NAME]
        check_outputs(src, [d / CSV_NAME, d / JSON_NAME])
        csv_path = d / CSV_NAME
        with atomic_open(csv_path) as fh:
            self.to_frame().to_csv(fh, index=False, float_format="%.12g")
        json_path = write_json(d / JSON_NAME, self.summary())
        return {"csv": csv_path, "json": json_path}

    @classmethod
    def load(cls, directory: str | Path) -> MeasuredFRF:
        """Read back what :meth:`save` wrote (without the per-period spectra)."""
        d = Path(directory)
        csv_path, json_path = d / CSV_NAME, d / JSON_NAME
        for p in (csv_path, json_path):
            if not p.is_file():
                raise InputError(p, None, "file not found")
        try:
            frame = pd.read_csv(csv_path)
            info = json.loads(json_path.read_text())
        except (ValueError, OSError) as exc:
            raise InputError(d, None, f"cannot read the frequency response ({exc})") from None
        if info.get("format") != FORMAT:
            raise InputError(json_path, "format", f"expected {FORMAT!r}")
        kw: dict[str, Any] = {"f_hz": frame["f_hz"].to_numpy(float)}
        for n in RESPONSES:
            try:
                kw[n] = frame[f"{n}_re"].to_numpy(float) + 1j * frame[f"{n}_im"].to_numpy(float)
                kw[f"{n}_std"] = frame[f"{n}_std"].to_numpy(float)
            except KeyError as exc:
                raise InputError(csv_path, str(exc).strip("'"), "missing column") from None
        return cls(**kw, method=info.get("method", "multisine"), settings=info.get("settings", {}),
                   meta=info.get("meta", {}), source=d)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: :meth:`summary` (what ``freqresp.json`` holds) and the lines with each
        response as ``[re, im]`` pairs and its standard errors."""
        lines = {n: {"re": self.response(n).real, "im": self.response(n).imag, "std": self.std(n)} for n in RESPONSES}
        return to_plain({**self.summary(), "f_hz": self.f_hz, "lines": lines})

    def plot(self, out_dir: str | Path, pressure_models: ModelMap | None = None,
             position_models: ModelMap | None = None, closed_loop_models: ModelMap | None = None) -> dict[str, Path]:
        """``freqresp_pressure.png`` (Fig. 12) and ``freqresp_position.png`` (Fig. 13), by
        :func:`plot_pressure_loop` and :func:`plot_position_loop`; optional linear predictions of
        f̂/f_ref, L_x and T are overlaid."""
        d = Path(out_dir)
        return {"pressure_loop": plot_pressure_loop(self, d / "freqresp_pressure.png", models=pressure_models),
                "position_loop": plot_position_loop(self, d / "freqresp_position.png", models=position_models,
                                                    closed_loop_models=closed_loop_models)}

    def report(self) -> str:
        """Human-readable lines: how it was measured, bandwidths and margins (± one standard deviation)."""
        s, m, bw = self.settings, self.margins(), self.bandwidths()
        u = self.uncertainty()

        def val(x: float, unit: str, key: str, fmt: str = ".2f") -> str:
            if not math.isfinite(x):
                return "not found in the band"
            sd = u.get(key)
            return f"{x:{fmt}}{'' if sd is None else f' ± {sd:{fmt}}'} {unit}".rstrip()

        lines = [f"frequency response ({self.method}, {len(self.f_hz)} lines {self.f_hz[0]:.3g}–{self.f_hz[-1]:.3g} Hz, "
                 f"{s.get('periods', '?')} periods, excitation peak {s.get('amplitude_N', float('nan')):.3g} N)"]
        exc = self.meta.get("pressure_excursion_Pa")
        if exc:
            lines.append(f"pressure excursion ch1 / ch2    {exc[0] / 1e3:.2f} / {exc[1] / 1e3:.2f} kPa (max |P − mean|)")
        lines.append(f"pressure bandwidth (−90°)       {val(bw.pressure_hz, 'Hz', 'pressure_hz')}")
        lines.append(f"position bandwidth (−3 dB of T) {val(bw.position_hz, 'Hz', 'position_hz')}")
        gm = val(m.gain_margin_db, "dB", "gain_margin_db")
        lines.append(f"position gain margin            {gm}" + (f" at {m.phase_crossover_hz:.2f} Hz" if math.isfinite(m.phase_crossover_hz) else ""))
        pm = val(m.phase_margin_deg, "deg", "phase_margin_deg", ".1f")
        lines.append(f"position phase margin           {pm}" + (f" at {m.gain_crossover_hz:.2f} Hz" if math.isfinite(m.gain_crossover_hz) else ""))
        lines.append(f"stability margin min|1 + L_x|   {m.stability_margin:.3f} at {m.stability_margin_hz:.2f} Hz")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    @property
    def warnings(self) -> list[str]:
        """Warnings about the measurement itself (valve saturation during the excitation)."""
        return [str(w) for w in self.meta.get("warnings", [])]
