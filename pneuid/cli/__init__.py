"""The ``pneuid`` command line. Each command parses its options, calls one library function,
prints its report and writes its files; errors in the user's input end as one line on stderr and
exit status 1 (the policy of :mod:`pneuid.cli.common`).

One module per command (:mod:`pneuid.cli.simulate`, :mod:`pneuid.cli.tune`, …), imported only when
its command runs or its own ``--help`` is asked for: the library modules they call pull in CasADi,
python-control and SciPy, which take seconds to import, and ``pneuid --help`` should not wait for them.
"""

from __future__ import annotations

from typing import Any

import click

from pneuid import __version__
from pneuid.cli.common import Progress, interrupted, reports_errors

__all__ = ["LAZY_COMMANDS", "LazyGroup", "Progress", "interrupted", "main", "reports_errors"]

LAZY_COMMANDS: dict[str, tuple[str, str, str]] = {
    "cache": ("pneuid.cli.cache", "cache_group",
              "The compiled-simulator cache ($PNEUID_CACHE or ~/.cache/pneuid)."),
    "datasets": ("pneuid.cli.datasets", "datasets_group", "The bundled logged runs."),
    "demo": ("pneuid.cli.demo", "demo_command",
             "Fit the valves, tune cases 1–3 and beyond, prove them on the simulator, write the report."),
    "export": ("pneuid.cli.export", "export_command",
               "Export the tuned discrete controller for a real-time target (JSON coefficients, C, FMU)."),
    "fit-valve": ("pneuid.cli.fit_valve", "fit_valve_command",
                  "Fit the valve polynomial NL, cracking voltages and delay to logged RUNS (CSV + TOML sidecar)."),
    "fit-stage": ("pneuid.cli.fit_stage", "fit_stage_command",
                  "Identify mass, friction, polytropic index, structural mode and sensor biases from free-piston RUNS."),
    "freqresp": ("pneuid.cli.freqresp", "freqresp_command",
                 "Measure f̂/f_ref and the position loop L_x on the simulator; print bandwidths and margins."),
    "inspect": ("pneuid.cli.inspect", "inspect_command",
                "Show what a logged RUN holds (CSV, .mat, .tdms, .mf4) and which command it is fit for."),
    "learn": ("pneuid.cli.learn", "learn_command",
              "Learn a feedforward table for the repeated scan (ILC, f_{k+1} = Q(f_k + L e_k))."),
    "robustness": ("pneuid.cli.robustness", "robustness_command",
                   "Check a controller on the corners and Monte Carlo plants of a tolerance set (margins, "
                   "stability, scan)."),
    "simulate": ("pneuid.cli.simulate", "simulate_command",
                 "Run the scan on the nonlinear simulator and print the tracking metrics (Table III)."),
    "tune": ("pneuid.cli.tune", "tune_command",
             "Tune pressure loops (PI, lead, notch, MSP K and ε) and the position loop for target margins "
             "on the sampled 1 kHz loop."),
}
"""Every command: name → (module, attribute, short help).

A command's module is imported only when it runs (or when its own ``--help`` is asked for); the
short help shown by ``pneuid --help`` is kept here (a test checks it against each command's docstring).
"""


class LazyGroup(click.Group):
    """A click group whose :data:`LAZY_COMMANDS` are imported on first use."""

    def invoke(self, ctx: click.Context) -> Any:
        # The error policy for every command: Ctrl-C anywhere (inside IPOPT too, see
        # pneuid.errors.interruptible), even outside a command's own wrapper, is one line and exit 130;
        # SIGTERM and SIGHUP stop the worker processes and unwind the same way (exit 143, 129).
        from pneuid.runtime.workers import signals_stop_workers

        try:
            with signals_stop_workers():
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
