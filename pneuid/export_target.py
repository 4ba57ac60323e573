"""What proves an exported controller on its target: test vectors, a replay program and an FMU.

Beside the JSON and C of :mod:`pneuid.export`, ``pneuid export`` writes:

``vectors.csv``
    The inputs of every sample of a scan (the measurements ``y`` the controller read on the
    nonlinear simulator and its exogenous inputs ``ext``, without a learned table: the C wrapper adds
    that itself) and the outputs the Python controller computed from them (the clipped commands
    ``u`` and the logged signals), each written with 17 significant digits so that it reads back
    bit for bit.
``main.c``
    A C99 program that links with the exported controller, replays ``vectors.csv`` through
    ``pneuid_ctrl_init``/``pneuid_ctrl_step`` and prints the largest difference against the expected
    outputs; exit 0 when every output equals its expected value to ``PNEUID_REPLAY_RTOL`` (0: bit
    for bit), 1 when not, 2 for an unreadable file.
``pneuid_controller.fmu``
    An FMI 2.0 co-simulation FMU of the same step: ``modelDescription.xml`` (inputs y and ext,
    outputs u and the logs, the sample time and the gains as calculated parameters), the sources,
    and the step compiled for this platform.  One ``fmi2DoStep`` of length T_s is one controller
    sample: it reads the inputs set at the communication point and sets the outputs computed from
    them (a sampled controller's outputs hold over the step); ``fmi2ExitInitializationMode`` calls
    ``pneuid_ctrl_init`` with the inputs set during initialisation.
"""

from __future__ import annotations

import platform
import subprocess
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import numpy as np
import pandas as pd

from pneuid.config import PlantConfig
from pneuid.control.cascade import LEARNED_COLUMN, CascadeController
from pneuid.errors import PneuidError
from pneuid.io import atomic_open
from pneuid.sim.interface import MEASUREMENT_NAMES

__all__ = ["FMU_NAME", "VectorSet", "scan_vectors", "write_vectors", "replay_main", "compile_replay",
           "fmu_platform", "fmu_parameters", "build_fmu", "model_description"]

FMU_NAME = "pneuid_controller"
"""Model identifier of the FMU (and the base name of its binary)."""
COMMAND_OUT = ("u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V")


@dataclass(frozen=True)
class VectorSet:
    """Test vectors of one controller: per sample the inputs and the expected outputs.

    Attributes
    ----------
    y : numpy.ndarray, shape (N, 3)
        Measurements p1_m, p2_m [Pa abs], x_m [m].
    ext : numpy.ndarray, shape (N, n_ext)
        Exogenous inputs in ``names_ext`` order, without a learned table's force.
    u : numpy.ndarray, shape (N, 4)
        Expected commands [V], clipped to 0–10 V.
    log : numpy.ndarray, shape (N, n_log)
        Expected logged signals.
    names_ext, names_log : tuple of str
    """

    y: np.ndarray
    ext: np.ndarray
    u: np.ndarray
    log: np.ndarray
    names_ext: tuple[str, ...]
    names_log: tuple[str, ...]

    def to_frame(self) -> pd.DataFrame:
        """One row per sample: ``y.*``, ``ext.*``, ``u.*``, ``log.*`` columns."""
        cols: dict[str, np.ndarray] = {}
        for prefix, names, arr in (("y", MEASUREMENT_NAMES, self.y), ("ext", self.names_ext, self.ext),
                                   ("u", COMMAND_OUT, self.u), ("log", self.names_log, self.log)):
            for j, n in enumerate(names):
                cols[f"{prefix}.{n}"] = arr[:, j]
        return pd.DataFrame(cols)


def scan_vectors(controller: CascadeController, plant: PlantConfig, trajectory: Any = None, seed: int = 0
                 ) -> VectorSet:
    """Run a scan on the nonlinear simulator, then replay its inputs through the Python step function.

    Parameters
    ----------
    controller : CascadeController
        The resolved controller (:func:`pneuid.control.cascade.controller_for`).
    plant : PlantConfig
        The plant the scan runs on.
    trajectory : Trajectory, optional
        Default: the scan of docs/design.md §10.1.
    seed : int
        Sensor-noise seed of the scan.
    """
    from pneuid.sim.scan import run_scan

    frame = run_scan(controller, plant, trajectory=trajectory, seed=seed).sim.frame
    y = frame[list(MEASUREMENT_NAMES)].to_numpy(dtype=float)
    full = controller.complete_ext(frame.drop(columns=[LEARNED_COLUMN], errors="ignore"), plant)
    ext_in = full[list(controller.ext_names)].to_numpy(dtype=float)
    raw = ext_in.copy()
    if controller.spec.learned is not None:  # the C wrapper adds the table to f_exc itself
        raw[:, controller.ext_names.index("f_exc_N")] -= controller.spec.learned.array(len(frame))
    step = controller.step_function(plant)
    theta = controller.parameters(plant)
    x = np.asarray(controller.initial_state(plant, y[0]), dtype=float).ravel()
    us, logs = [], []
    for yk, ek in zip(y, ext_in):
        xn, u, lg = step(x, yk, ek, theta)
        x = np.asarray(xn, dtype=float).ravel()
        us.append(np.clip(np.asarray(u, dtype=float).ravel(), 0.0, 10.0))
        logs.append(np.asarray(lg, dtype=float).ravel())
    return VectorSet(y, raw, np.array(us), np.array(logs).reshape(len(us), -1), tuple(controller.ext_names),
                     tuple(controller.log_names))


def write_vectors(vectors: VectorSet, path: str | Path) -> Path:
    """Write the vectors as CSV with 17 significant digits (a round trip is exact), atomically."""
    with atomic_open(path) as fh:
        vectors.to_frame().to_csv(fh, index=False, float_format="%.17g")
    return Path(path)


def replay_main(controller_header: str = "pneuid_controller.h") -> str:
    """The C source of ``main.c``: replay ``vectors.csv`` and report the largest difference."""
    return f"""/* main.c -- replays vectors.csv through the exported controller and reports the largest
 * difference from the outputs pneuid's Python controller computed (generated by pneuid export).
 *
 *   cc -std=c99 -O2 -ffp-contract=off main.c pneuid_controller.c -lm -o replay && ./replay vectors.csv
 *
 * Exit status: 0 when every output matches to PNEUID_REPLAY_RTOL (0 = bit for bit), 1 when one does
 * not, 2 when the file cannot be read. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "{controller_header}"

#ifndef PNEUID_REPLAY_RTOL
#define PNEUID_REPLAY_RTOL 0.0
#endif

#define NCOL (PNEUID_CTRL_NY + PNEUID_CTRL_NEXT + PNEUID_CTRL_NU + PNEUID_CTRL_NLOG)

static int read_row(FILE* f, double* row) {{
  int i;
  for (i = 0; i < NCOL; ++i) {{
    if (fscanf(f, i == 0 ? " %lf" : " ,%lf", &row[i]) != 1) return 0;
  }}
  return 1;
}}

int main(int argc, char** argv) {{
  static pneuid_ctrl_t ctrl;
  double row[NCOL], u[PNEUID_CTRL_NU], lg[PNEUID_CTRL_NLOG];
  double worst_abs = 0.0, worst_rel = 0.0;
  long n = 0, bad = 0, worst_row = -1;
  int i, c, worst_col = -1;
  FILE* f = fopen(argc > 1 ? argv[1] : "vectors.csv", "r");
  if (f == NULL) {{ fprintf(stderr, "cannot open %s\\n", argc > 1 ? argv[1] : "vectors.csv"); return 2; }}
  while ((c = fgetc(f)) != EOF && c != '\\n') {{}}  /* the header line */
  while (read_row(f, row)) {{
    const double* y = row;
    const double* ext = row + PNEUID_CTRL_NY;
    const double* want = row + PNEUID_CTRL_NY + PNEUID_CTRL_NEXT;
    if (n == 0 && pneuid_ctrl_init(&ctrl, y) != PNEUID_CTRL_OK) {{ fprintf(stderr, "init failed\\n"); return 2; }}
    if (pneuid_ctrl_step(&ctrl, y, ext, u, lg) != PNEUID_CTRL_OK) {{ fprintf(stderr, "step %ld failed\\n", n); return 1; }}
    for (i = 0; i < PNEUID_CTRL_NU + PNEUID_CTRL_NLOG; ++i) {{
      double got = i < PNEUID_CTRL_NU ? u[i] : lg[i - PNEUID_CTRL_NU];
      double d = fabs(got - want[i]);
      double r = d / fmax(fabs(want[i]), 1e-300);
      if (d > PNEUID_REPLAY_RTOL * fabs(want[i])) ++bad;
      if (d > worst_abs) {{ worst_abs = d; worst_rel = r; worst_row = n; worst_col = i; }}
    }}
    ++n;
  }}
  fclose(f);
  if (n == 0) {{ fprintf(stderr, "no vectors read\\n"); return 2; }}
  if (worst_row < 0) {{
    printf("%ld samples, %d outputs each: every output identical to the expected one (bit for bit)\\n", n,
           PNEUID_CTRL_NU + PNEUID_CTRL_NLOG);
  }} else {{
    printf("%ld samples, %d outputs each: largest difference %.3g (relative %.3g) at sample %ld, output %d; "
           "%ld outside the tolerance %.3g\\n", n, PNEUID_CTRL_NU + PNEUID_CTRL_NLOG, worst_abs, worst_rel,
           worst_row, worst_col, bad, (double)PNEUID_REPLAY_RTOL);
  }}
  return bad ? 1 : 0;
}}
"""


# ====================================================================== FMU
def fmu_platform() -> str:
    """The FMI 2.0 platform folder of this machine (``linux64``, ``darwin64``, ``win64``)."""
    system = platform.system().lower()
    bits = "64" if platform.architecture()[0].startswith("64") else "32"
    name = {"linux": "linux", "darwin": "darwin", "windows": "win"}.get(system, system)
    return f"{name}{bits}"


def _shared_suffix() -> str:
    return {"darwin": ".dylib", "windows": ".dll"}.get(platform.system().lower(), ".so")


def model_description(controller: CascadeController, ts: float, parameters: dict[str, float], guid: str) -> str:
    """The FMI 2.0 ``modelDescription.xml`` of the controller FMU."""
    rows: list[str] = []
    outputs: list[int] = []
    vr = 0

    def var(name: str, causality: str, variability: str, desc: str, start: float | None = None,
            initial: str | None = None) -> None:
        nonlocal vr
        attrs = f'name="{escape(name)}" valueReference="{vr}" causality="{causality}" variability="{variability}"'
        if initial:
            attrs += f' initial="{initial}"'
        start_attr = "" if start is None else f' start="{start!r}"'
        rows.append(f'    <ScalarVariable {attrs} description="{escape(desc)}"><Real{start_attr}/></ScalarVariable>')
        vr += 1

    for n in MEASUREMENT_NAMES:
        var(n, "input", "continuous", "measurement y", 0.0)
    for n in controller.ext_names:
        var(n, "input", "continuous", "exogenous input ext", 0.0)
    first_out = vr
    for n in COMMAND_OUT:
        var(n, "output", "discrete", "valve command, clipped to 0-10 V", initial="exact", start=0.0)
    for n in controller.log_names:
        var(n, "output", "discrete", "logged signal", initial="exact", start=0.0)
    outputs = list(range(first_out + 1, vr + 1))  # 1-based indices into ModelVariables
    first_par = vr
    for n in parameters:
        var(n, "calculatedParameter", "fixed", "built into the compiled step (read only)", initial="calculated")
    mv = "\n".join(rows)
    outs = "\n".join(f'      <Unknown index="{i}"/>' for i in outputs)
    # The outputs start exact (0 V before the first step); the calculated parameters are the unknowns
    # of initialisation.
    init = "\n".join(f'      <Unknown index="{i}"/>' for i in range(first_par + 1, vr + 1))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{FMU_NAME}" guid="{{{guid}}}"
    description="pneuid cascade controller '{escape(controller.spec.name)}' ({controller.spec.structure})"
    generationTool="pneuid" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{FMU_NAME}" canHandleVariableCommunicationStepSize="false"
      canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true"/>
  <DefaultExperiment startTime="0.0" stepSize="{ts!r}"/>
  <ModelVariables>
{mv}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{outs}
    </Outputs>
    <InitialUnknowns>
{init}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


_FMI2_DECLS = r"""
/* The FMI 2.0 types and the co-simulation functions this FMU exports (FMI 2.0 standard). */
typedef void* fmi2Component;
typedef void* fmi2ComponentEnvironment;
typedef void* fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char* fmi2String;
typedef char fmi2Byte;
#define fmi2True 1
#define fmi2False 0
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef void* (*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void*);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);
typedef struct {
  const fmi2CallbackLogger logger;
  const fmi2CallbackAllocateMemory allocateMemory;
  const fmi2CallbackFreeMemory freeMemory;
  const fmi2StepFinished stepFinished;
  const fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;
#if defined(_WIN32)
#define FMI2_EXPORT __declspec(dllexport)
#else
#define FMI2_EXPORT __attribute__((visibility("default")))
#endif
"""


def _fmu_source(controller: CascadeController, ts: float, parameters: dict[str, float], guid: str) -> str:
    n_in = 3 + controller.n_ext
    n_out = 4 + len(controller.log_names)
    pvals = ", ".join(repr(float(v)) for v in parameters.values()) or "0.0"
    return f"""/* fmi2_{FMU_NAME}.c -- FMI 2.0 co-simulation wrapper of the exported pneuid controller
 * (generated by pneuid export). One fmi2DoStep of T_s = {ts!r} s is one controller sample. */
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include "{FMU_NAME}.h"
{_FMI2_DECLS}
#define N_IN {n_in}
#define N_OUT {n_out}
#define N_PAR {len(parameters)}
#define TS {ts!r}
static const char* const GUID = "{{{guid}}}";
static const double PARAMS[N_PAR > 0 ? N_PAR : 1] = {{{pvals}}};

typedef struct {{
  pneuid_ctrl_t ctrl;
  double in[N_IN];
  double out[N_OUT];
  double time;
  int initialised;
  fmi2CallbackFunctions cb;
  char name[64];
}} Instance;

FMI2_EXPORT const char* fmi2GetTypesPlatform(void) {{ return "default"; }}
FMI2_EXPORT const char* fmi2GetVersion(void) {{ return "2.0"; }}
FMI2_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {{
  (void)c; (void)on; (void)n; (void)cat; return fmi2OK;
}}

FMI2_EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                                         const fmi2CallbackFunctions* functions, fmi2Boolean visible,
                                         fmi2Boolean logging) {{
  Instance* s;
  (void)location; (void)visible; (void)logging;
  if (type != fmi2CoSimulation || guid == NULL || strcmp(guid, GUID) != 0) return NULL;
  s = (Instance*)calloc(1, sizeof(Instance));
  if (s == NULL) return NULL;
  if (functions != NULL) memcpy((void*)&s->cb, functions, sizeof(fmi2CallbackFunctions));
  if (name != NULL) strncpy(s->name, name, sizeof(s->name) - 1);
  return s;
}}

FMI2_EXPORT void fmi2FreeInstance(fmi2Component c) {{ free(c); }}

FMI2_EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                                           fmi2Boolean stopDef, fmi2Real stop) {{
  (void)tolDef; (void)tol; (void)stopDef; (void)stop;
  if (c == NULL) return fmi2Error;
  ((Instance*)c)->time = start;
  return fmi2OK;
}}

FMI2_EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {{ return c ? fmi2OK : fmi2Error; }}

FMI2_EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {{
  Instance* s = (Instance*)c;
  if (s == NULL || pneuid_ctrl_init(&s->ctrl, s->in) != PNEUID_CTRL_OK) return fmi2Error;
  s->initialised = 1;
  return fmi2OK;
}}

FMI2_EXPORT fmi2Status fmi2Terminate(fmi2Component c) {{ return c ? fmi2OK : fmi2Error; }}

FMI2_EXPORT fmi2Status fmi2Reset(fmi2Component c) {{
  Instance* s = (Instance*)c;
  if (s == NULL) return fmi2Error;
  memset(s->in, 0, sizeof(s->in));
  memset(s->out, 0, sizeof(s->out));
  s->initialised = 0;
  return fmi2OK;
}}

FMI2_EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {{
  Instance* s = (Instance*)c;
  size_t i;
  if (s == NULL) return fmi2Error;
  for (i = 0; i < n; ++i) {{
    unsigned int r = vr[i];
    if (r < N_IN) value[i] = s->in[r];
    else if (r < N_IN + N_OUT) value[i] = s->out[r - N_IN];
    else if (r < N_IN + N_OUT + N_PAR) value[i] = PARAMS[r - N_IN - N_OUT];
    else return fmi2Error;
  }}
  return fmi2OK;
}}

FMI2_EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {{
  Instance* s = (Instance*)c;
  size_t i;
  if (s == NULL) return fmi2Error;
  for (i = 0; i < n; ++i) {{
    if (vr[i] >= N_IN) return fmi2Error;  /* only inputs can be set */
    s->in[vr[i]] = value[i];
  }}
  return fmi2OK;
}}

FMI2_EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {{
  (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}}
FMI2_EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {{
  (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}}
FMI2_EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {{
  (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}}
FMI2_EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {{
  (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}}
FMI2_EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {{
  (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}}
FMI2_EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {{
  (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}}
FMI2_EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* st) {{ (void)c; (void)st; return fmi2Error; }}
FMI2_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) {{ (void)c; (void)st; return fmi2Error; }}
FMI2_EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* st) {{ (void)c; (void)st; return fmi2Error; }}
FMI2_EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t* n) {{
  (void)c; (void)st; (void)n; return fmi2Error;
}}
FMI2_EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n) {{
  (void)c; (void)st; (void)b; (void)n; return fmi2Error;
}}
FMI2_EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate* st) {{
  (void)c; (void)b; (void)n; (void)st; return fmi2Error;
}}
FMI2_EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
    const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {{
  (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz; return fmi2Error;
}}
FMI2_EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Integer order[], const fmi2Real v[]) {{
  (void)c; (void)vr; (void)n; (void)order; (void)v; return fmi2Error;
}}
FMI2_EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Integer order[], fmi2Real v[]) {{
  (void)c; (void)vr; (void)n; (void)order; (void)v; return fmi2Error;
}}

FMI2_EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {{
  Instance* s = (Instance*)c;
  (void)noSetPrior;
  if (s == NULL || !s->initialised) return fmi2Error;
  if (fabs(h - TS) > 1e-9 * TS) return fmi2Error;  /* one step is one controller sample */
  if (pneuid_ctrl_step(&s->ctrl, s->in, s->in + PNEUID_CTRL_NY, s->out, s->out + PNEUID_CTRL_NU) != PNEUID_CTRL_OK)
    return fmi2Error;
  s->time = t + h;
  return fmi2OK;
}}

FMI2_EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {{ (void)c; return fmi2Error; }}
FMI2_EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* v) {{
  (void)c; (void)k; (void)v; return fmi2Discard;
}}
FMI2_EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v) {{
  Instance* s = (Instance*)c;
  if (s == NULL || k != fmi2LastSuccessfulTime) return fmi2Discard;
  *v = s->time;
  return fmi2OK;
}}
FMI2_EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* v) {{
  (void)c; (void)k; (void)v; return fmi2Discard;
}}
FMI2_EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v) {{
  (void)c; (void)k; (void)v; return fmi2Discard;
}}
FMI2_EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* v) {{
  (void)c; (void)k; (void)v; return fmi2Discard;
}}
"""


def fmu_parameters(controller: CascadeController) -> dict[str, float]:
    """The read-only parameters the FMU shows: T_s and each loop's PI gains, the predictors' K and ε."""
    spec = controller.spec
    out = {"ts_s": float(spec.ts_s), "position.kp_N_m": spec.position.kp, "position.ki_N_m_s": spec.position.ki}
    for i, (g, p) in enumerate(zip(spec.pressure, spec.predictor), 1):
        out[f"pressure{i}.kp_1_s"] = g.kp
        out[f"pressure{i}.ki_1_s2"] = g.ki
        if p.type == "msp":
            out[f"pressure{i}.predictor.K"] = p.K
            out[f"pressure{i}.predictor.eps_rad_s"] = p.eps_rad_s
    return {k: float(v) for k, v in out.items()}


def build_fmu(controller: CascadeController, ts: float, c_source: str, h_source: str, path: str | Path,
              cc: str) -> Path:
    """Compile the controller into an FMI 2.0 co-simulation FMU at ``path`` (written atomically).

    Parameters
    ----------
    controller : CascadeController
    ts : float
        T_s [s] (the FMU's only communication step).
    c_source, h_source : str
        The exported controller's C source and header (:func:`pneuid.export.generate_c`).
    path : str or Path
        The ``.fmu`` to write.
    cc : str
        The C compiler (:func:`pneuid.runtime.compile.compiler`).

    Raises
    ------
    PneuidError
        The compiler failed (its last lines in the message).
    """
    guid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"pneuid:{controller.spec.key()}:{ts!r}"))
    params = fmu_parameters(controller)
    wrapper = _fmu_source(controller, ts, params, guid)
    xml = model_description(controller, ts, params, guid)
    lib_name = FMU_NAME + _shared_suffix()
    with tempfile.TemporaryDirectory(prefix="pneuid_fmu_") as tmp:
        t = Path(tmp)
        (t / f"{FMU_NAME}.c").write_text(c_source, encoding="utf-8")
        (t / f"{FMU_NAME}.h").write_text(h_source, encoding="utf-8")
        (t / f"fmi2_{FMU_NAME}.c").write_text(wrapper, encoding="utf-8")
        lib = t / lib_name
        cmd = [cc, "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-fvisibility=hidden",
               f"-I{t}", str(t / f"fmi2_{FMU_NAME}.c"), str(t / f"{FMU_NAME}.c"), "-o", str(lib), "-lm"]
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if run.returncode != 0:
            tail = " | ".join((run.stderr or run.stdout).strip().splitlines()[-3:])
            raise PneuidError(f"the FMU did not compile ({cc}: {tail})")
        with atomic_open(path, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.write(lib, f"binaries/{fmu_platform()}/{lib_name}")
            for name in (f"{FMU_NAME}.c", f"{FMU_NAME}.h", f"fmi2_{FMU_NAME}.c"):
                z.write(t / name, f"sources/{name}")
    return Path(path)


def compile_replay(out_dir: str | Path, cc: str, work: str | Path) -> Path:
    """Compile ``main.c`` with the exported controller in ``out_dir`` into ``work``; return the program."""
    out, exe = Path(out_dir), Path(work) / "replay"
    cmd = [cc, "-std=c99", "-O2", "-ffp-contract=off", f"-I{out}", str(out / "main.c"),
           str(out / f"{FMU_NAME}.c"), "-o", str(exe), "-lm"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if run.returncode != 0:
        raise PneuidError(f"main.c did not compile ({cc}: {run.stderr.strip()[-300:]})")
    return exe
