"""The ``pneuid`` command line. Each command parses its options, calls one library function,
prints its report and writes its files; errors in the user's input end as one line on stderr and
exit status 1."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from pneuid import __version__
from pneuid.errors import PneuidError


def reports_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a :class:`PneuidError` into ``Error: <file>: <field>: <problem>`` and exit 1."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except PneuidError as exc:
            raise click.ClickException(str(exc)) from None

    return wrapper


class Progress:
    """A tqdm bar on stderr, silent when stderr is not a terminal unless forced."""

    def __init__(self, desc: str, total: int, enabled: bool | None = None) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit="", leave=False, file=sys.stderr,
                        disable=(not sys.stderr.isatty()) if enabled is None else not enabled)

    def __call__(self, done: int, total: int) -> None:
        self.bar.total = total
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pneuid")
def main() -> None:
    """pneuid: identify, tune and validate a pneumatic scan stage with time-delay compensation.

    The pipeline: logged runs → fit-valve (valve polynomial NL, delay, NL⁻¹) → tune (pressure
    loops with the modified Smith predictor, position loop) → simulate (nonlinear plant).
    """


@main.command("simulate")
@click.option("--controller", "controller_path", type=click.Path(dir_okay=False), default=None,
              help="Controller file (TOML, as `pneuid tune` writes it); default: a simple PI + lead cascade.")
@click.option("--plant", "plant_path", type=click.Path(dir_okay=False), default=None,
              help="Plant configuration TOML (default: the built-in plant of DESIGN §4).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for timeseries.csv, scan_metrics.json and scan.png.")
@click.option("--cycles", type=click.IntRange(1, 100), default=1, show_default=True, help="Back-and-forth scans.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise.")
@click.option("--no-compile", is_flag=True, help="Use CasADi's virtual machine instead of compiled C.")
@reports_errors
def simulate_command(controller_path: str | None, plant_path: str | None, out_dir: str | None, cycles: int,
                     seed: int, no_compile: bool) -> None:
    """Run the scan on the nonlinear simulator and print the tracking metrics (Table III)."""
    from pneuid.config import load_plant
    from pneuid.io import write_json
    from pneuid.sim.controllers import SimpleCascade
    from pneuid.sim.scan import run_scan

    plant = load_plant(plant_path)
    if controller_path:
        from pneuid.control.cascade import controller_for, load_controller

        spec = load_controller(controller_path)
        controller = controller_for(spec, plant, controller_path)
        label = f"{spec.name} ({spec.structure})"
    else:
        controller, label = SimpleCascade(), "simple PI + lead cascade"
    bar = Progress("simulate", 1)
    try:
        scan = run_scan(controller, plant, cycles=cycles, seed=seed, compiled=not no_compile, progress=bar)
    finally:
        bar.close()
    traj, metrics = scan.trajectory, dict(scan.metrics, controller=label)
    click.echo(f"scan: {traj.duration:.2f} s, {traj.timepts.size} samples, controller: {label}")
    click.echo(scan.report())
    if out_dir:
        from pneuid.report.plots import plot_scan

        out = Path(out_dir)
        scan.sim.save(out / "timeseries.csv")
        write_json(out / "scan_metrics.json", metrics)
        plot_scan(scan.sim.frame, out / "scan.png", f"scan, {label}")
        click.echo(f"wrote {out / 'timeseries.csv'}, {out / 'scan_metrics.json'}, {out / 'scan.png'}")


@main.group("datasets")
def datasets_group() -> None:
    """The bundled logged runs."""


@datasets_group.command("generate")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Target folder (default: the repository's datasets/).")
@click.option("--seed", type=int, default=2026, show_default=True)
@reports_errors
def datasets_generate_command(out_dir: str | None, seed: int) -> None:
    """Regenerate the bundled logs from the simulation plant (seeded, deterministic)."""
    from pneuid.sim.bench import default_dataset_dir, generate_datasets

    target = Path(out_dir) if out_dir else default_dataset_dir()
    for path, n in generate_datasets(target, seed=seed):
        click.echo(f"wrote {path} ({n} samples)")


@main.command("demo")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="out/demo", show_default=True,
              help="Folder for the report and every intermediate file.")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of the logged runs (default: the bundled datasets/).")
@click.option("--quick", is_flag=True, help="Coarser frequency responses (faster).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise.")
@reports_errors
def demo_command(out_dir: str, data_dir: str | None, quick: bool, seed: int) -> None:
    """Fit the valves, tune cases 1–3 and beyond, prove them on the simulator, write the report."""
    from pneuid.demo import run_demo

    m = run_demo(out_dir, data_dir=data_dir, quick=quick, seed=seed, say=lambda s: click.echo(s, err=True))
    click.echo(_summary(Path(out_dir)))
    click.echo(f"wrote {out_dir}/REPORT.md and {len(m['outputs'])} files in {m['wall_time']['total_s']:.0f} s")


def _summary(out: Path) -> str:
    import pandas as pd

    t3 = pd.read_csv(out / "table3_scan.csv", index_col="case")
    t1 = pd.read_csv(out / "table1_pressure.csv", index_col="case")
    t2 = pd.read_csv(out / "table2_position.csv", index_col="case")
    lines = ["case     pressure BW [Hz]  position BW [Hz]  max position error [µm]   (paper)"]
    for c in t3.index:
        paper = t3.loc[c, "paper_position_um"]
        lines.append(f"{c:<8} {t1.loc[c, 'sim_bandwidth_hz']:16.1f} {t2.loc[c, 'sim_bandwidth_hz']:17.1f} "
                     f"{t3.loc[c, 'sim_position_um']:24.1f}   ({'–' if pd.isna(paper) else f'{paper:.1f}'})")
    return "\n".join(lines)


def _register() -> None:
    # Each command lives beside the library code it calls; the group only collects them.
    from pneuid.export_cli import export_command
    from pneuid.identify.cli import fit_valve_command
    from pneuid.sim.freqresp_cli import freqresp_command
    from pneuid.tuning.cli import tune_command

    main.add_command(fit_valve_command)
    main.add_command(tune_command)
    main.add_command(freqresp_command)
    main.add_command(export_command)


_register()

if __name__ == "__main__":  # pragma: no cover
    main()
