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
from pneuid.errors import EXIT_INTERRUPTED, PneuidError


def interrupted() -> click.exceptions.Exit:
    """Print the one line of a Ctrl-C and return the exit (status 130) to raise.

    Click's own answer to a KeyboardInterrupt is "Aborted!" and status 1, which a script cannot tell
    from bad input; 130 (128 + SIGINT) is what a shell reports for a command stopped by Ctrl-C.
    """
    click.echo("interrupted", err=True)
    return click.exceptions.Exit(EXIT_INTERRUPTED)


def reports_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a :class:`PneuidError` into ``Error: <file>: <field>: <problem>`` and exit 1, Ctrl-C into exit 130."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except PneuidError as exc:
            raise click.ClickException(str(exc)) from None
        except KeyboardInterrupt:
            raise interrupted() from None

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


LAZY_COMMANDS: dict[str, tuple[str, str, str]] = {
    "fit-valve": ("pneuid.identify.cli", "fit_valve_command",
                  "Fit the valve polynomial NL, cracking voltages and delay to logged RUNS (CSV + TOML sidecar)."),
    "fit-stage": ("pneuid.identify.stage_cli", "fit_stage_command", "Identify mass, friction, polytropic index, structural mode and sensor biases from free-piston RUNS."),  # noqa: E501
    "tune": ("pneuid.tuning.cli", "tune_command",
             "Tune pressure loops (PI, lead, notch, MSP K and ε) and the position loop for target margins "
             "on the sampled 1 kHz loop."),
    "freqresp": ("pneuid.sim.freqresp_cli", "freqresp_command",
                 "Measure f̂/f_ref and the position loop L_x on the simulator; print bandwidths and margins."),
    "export": ("pneuid.export_cli", "export_command",
               "Export the tuned discrete controller for a real-time target (JSON coefficients and C)."),
    "learn": ("pneuid.learn_cli", "learn_command",
              "Learn a feedforward table for the repeated scan (ILC, f_{k+1} = Q(f_k + L e_k))."),
    "robustness": ("pneuid.robustness_cli", "robustness_command",
                   "Check a controller on the corners and Monte Carlo plants of a tolerance set (margins, "
                   "stability, scan)."),
}
"""Commands that live beside the library code they call: (module, attribute, short help).

They are imported only when they run (or when their own ``--help`` is asked for), because their
modules pull in CasADi, python-control and SciPy, which take seconds to import; the short help
shown by ``pneuid --help`` is kept here (a test checks it against each command's docstring).
"""


class LazyGroup(click.Group):
    """A click group whose :data:`LAZY_COMMANDS` are imported on first use."""

    def invoke(self, ctx: click.Context) -> Any:
        # The error policy for every command, the lazily imported ones included: Ctrl-C anywhere
        # (inside IPOPT too, see pneuid.errors.interruptible) is one line and exit status 130.
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            raise interrupted() from None

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *LAZY_COMMANDS})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in LAZY_COMMANDS and cmd_name not in self.commands:
            import importlib

            module, attr, _ = LAZY_COMMANDS[cmd_name]
            self.add_command(getattr(importlib.import_module(module), attr), cmd_name)
        return super().get_command(ctx, cmd_name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # As click's own listing, but a lazy command's short help comes from LAZY_COMMANDS, so
        # listing the commands imports none of them.
        names = self.list_commands(ctx)
        if not names:
            return
        limit = formatter.width - 6 - max(len(n) for n in names)
        rows = []
        for name in names:
            if name in LAZY_COMMANDS and name not in self.commands:
                rows.append((name, click.Command(name, help=LAZY_COMMANDS[name][2]).get_short_help_str(limit)))
                continue
            cmd = self.get_command(ctx, name)
            if cmd is not None and not cmd.hidden:
                rows.append((name, cmd.get_short_help_str(limit)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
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
              help="Plant configuration TOML (default: the built-in plant of docs/design.md §4).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for timeseries.csv, scan_metrics.json, scan.png and the run as a logged run "
                   "(run.csv + run.toml, the contract of docs/design.md §3.1, with x_m).")
@click.option("--cycles", type=click.IntRange(1, 100), default=1, show_default=True, help="Back-and-forth scans.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise.")
@click.option("--no-compile", is_flag=True, help="Use CasADi's virtual machine instead of compiled C.")
@reports_errors
def simulate_command(controller_path: str | None, plant_path: str | None, out_dir: str | None, cycles: int,
                     seed: int, no_compile: bool) -> None:
    """Run the scan on the nonlinear simulator and print the tracking metrics (Table III)."""
    from pneuid.config import load_plant
    from pneuid.data import save_run
    from pneuid.io import check_outputs, valve_model_file, write_json
    from pneuid.sim.controllers import SimpleCascade
    from pneuid.sim.scan import run_scan

    spec = None
    if controller_path:
        from pneuid.control.cascade import load_controller

        spec = load_controller(controller_path)
    if out_dir:
        check_outputs([controller_path, plant_path,
                       valve_model_file(spec.valve_model, controller_path) if spec is not None else None],
                      [Path(out_dir) / n for n in ("timeseries.csv", "scan_metrics.json", "scan.png",
                                                   "run.csv", "run.toml")])
    plant = load_plant(plant_path)
    if spec is not None:
        from pneuid.control.cascade import controller_for

        from pneuid.tuning.check import unstable_loops

        for msg in unstable_loops(spec, plant, controller_path):  # a hand-edited file: say so before it runs
            click.echo(f"warning: {controller_path}: {msg}", err=True)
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
        # The measured signals once more in the logged-run contract, so that a simulated free-piston
        # run feeds every identification command as a real log would.
        run_csv = save_run(_as_logged_run(scan, label, seed), None, out / "run.csv")
        click.echo(f"wrote {out / 'timeseries.csv'}, {out / 'scan_metrics.json'}, {out / 'scan.png'}, "
                   f"{run_csv}, {run_csv.with_suffix('.toml')}")


def _as_logged_run(scan: Any, label: str, seed: int) -> Any:
    """The scan's measured signals as a :class:`pneuid.data.Run`, with notes saying where it came from."""
    import dataclasses

    run = scan.sim.to_run()
    notes = {"generated_by": "pneuid simulate", "controller": label, "seed": seed,
             "native_simulator": bool(scan.sim.native)}
    return dataclasses.replace(run, meta=dataclasses.replace(run.meta, notes=notes))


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
    from pneuid.io import check_writable
    from pneuid.sim.bench import default_dataset_dir, generate_datasets

    target = Path(out_dir) if out_dir else default_dataset_dir()
    check_writable(target)  # before the runs are simulated (it reads no file an output could replace)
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
        if c not in t1.index:  # a scan-only row (beyond's gains with another feedforward)
            lines.append(f"{c:<43} {t3.loc[c, 'sim_position_um']:24.1f}")
            continue
        lines.append(f"{c:<8} {t1.loc[c, 'sim_bandwidth_hz']:16.1f} {t2.loc[c, 'sim_bandwidth_hz']:17.1f} "
                     f"{t3.loc[c, 'sim_position_um']:24.1f}   ({'–' if pd.isna(paper) else f'{paper:.1f}'})")
    return "\n".join(lines)


@main.group("cache")
def cache_group() -> None:
    """The compiled-simulator cache ($PNEUID_CACHE or ~/.cache/pneuid)."""


@cache_group.command("clear")
@reports_errors
def cache_clear_command() -> None:
    """Remove every compiled library from the cache (they are rebuilt when next needed)."""
    from pneuid.sim.compile import cache_dir, clear_cache

    try:
        n = clear_cache()
    except OSError as exc:
        raise click.ClickException(f"{cache_dir()}: cannot clear the cache: {exc.strerror or exc}") from None
    click.echo(f"removed {n} compiled librar{'y' if n == 1 else 'ies'} from {cache_dir()}")


@cache_group.command("info")
@reports_errors
def cache_info_command() -> None:
    """Print the cache folder, its number of entries, their size and the bound on their number."""
    from pneuid.sim.compile import cache_dir, cache_entries, max_entries

    libs = cache_entries()
    size = sum(p.stat().st_size for p in libs)
    click.echo(f"{cache_dir()}: {len(libs)} compiled libraries, {size / 1e6:.1f} MB (keeps at most {max_entries()})")


if __name__ == "__main__":  # pragma: no cover
    main()
