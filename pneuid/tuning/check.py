"""Is a controller file's cascade stable on its design model?  Asked before a hand-edited controller is simulated or exported.

The verdict is the one ``pneuid tune`` proves (docs/design.md §9.2): the spectral radius of each
sampled pressure loop's closed-loop state matrix and of the whole sampled cascade's, on the design
model of the plant with the valve timing of the controller's valve model.  It costs milliseconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pneuid.config import PlantConfig

__all__ = ["unstable_loops"]


def _valve_timing(spec: Any, source: str | Path | None) -> Any:
    if spec.valve_model == "plant":
        return None
    from pneuid.identify.valve_model import load_valve
    from pneuid.tuning.model import as_valve_timing

    path = Path(spec.valve_model)
    if not path.is_absolute() and source is not None:
        path = Path(source).parent / path
    return as_valve_timing(load_valve(path))


def unstable_loops(spec: Any, plant: PlantConfig, source: str | Path | None = None) -> list[str]:
    """What is unstable about ``spec`` (a CascadeSpec) on the sampled design model of ``plant``, in words.

    Parameters
    ----------
    spec : CascadeSpec
        The controller.
    plant : PlantConfig
        The plant it is to run on (mass, friction, mode, sensor lag, T_s; the valve timing comes
        from the controller's valve model, or from the plant for ``valve_model = "plant"``).
    source : path, optional
        The controller file (a relative valve-model path is taken from its folder).

    Returns
    -------
    list of str
        Empty when every pressure loop and the whole cascade are stable.
    """
    from pneuid.tuning.model import DesignModel
    from pneuid.tuning.sampled import cascade_state_matrix, sampled_loops, spectral_radius

    model = DesignModel.from_plant(plant, _valve_timing(spec, source))
    sl = sampled_loops(model, spec.pressure, spec.predictor)
    out = []
    for i in (0, 1):
        rho = spectral_radius(sl.pressure_state_matrix(i))
        if rho >= 1.0:
            out.append(f"pressure loop {i + 1} is unstable on the sampled design model (spectral radius {rho:.4f} >= 1)")
    rho = spectral_radius(cascade_state_matrix(model, spec.position, spec.pressure, spec.predictor))
    if rho >= 1.0:
        out.append(f"the cascade (position loop on the pressure loops) is unstable on the sampled design model "
                   f"(spectral radius {rho:.4f} >= 1)")
    return out
