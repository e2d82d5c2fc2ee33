"""Run a scenario: truth parameters from the config, the driver, the vehicle kernel."""
from __future__ import annotations

from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..config import load_config
from .driver import Controllers, NominalVehicle
from .params import VehicleParams, params_from_config
from .scenarios import DriverModel, Scenario, get_scenario
from .vehicle import InitialState, KernelOutput, simulate

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "demo-ev.toml"


def default_config() -> Path:
    """The shipped demo config: in the source tree (clone or editable install), else
    ``config/demo-ev.toml`` under the working directory (a regular install run from a clone)."""
    for p in (DEFAULT_CONFIG, Path.cwd() / "config" / "demo-ev.toml"):
        if p.is_file():
            return p
    from ..errors import InputError
    raise InputError("the shipped config/demo-ev.toml is not next to this installation; "
                     "pass --config PATH (e.g. config/demo-ev.toml of a canest clone)")


@dataclass
class SimRun:
    scenario: Scenario
    seed: int
    duration_s: float
    params: VehicleParams
    config: object                 # LoadedConfig
    out: KernelOutput
    excitations: list
    manoeuvres: list
    rng_seed_sequence: np.random.SeedSequence


def apply_overrides(obj, overrides: dict):
    """``dataclasses.replace`` that descends into nested parameter dataclasses:
    ``{"rolling_resistance": 0.013, "sensors": {"imu_mount_pitch_rad": 0.0}}``."""
    if not overrides:
        return obj
    known = {f.name for f in fields(obj)}
    kw = {}
    for k, v in overrides.items():
        if k not in known:
            raise ValueError(f"vehicle.{k}: unknown parameter of {type(obj).__name__} "
                             f"(known: {', '.join(sorted(known))})")
        cur = getattr(obj, k)
        if isinstance(v, dict) and is_dataclass(cur):
            v = apply_overrides(cur, v)
        elif isinstance(v, list):
            v = tuple(v)
        kw[k] = v
    return replace(obj, **kw)


def check_scenario(sc: Scenario, config) -> None:
    """Raise ValueError for what would fail later: unknown vehicle overrides, unknown seats."""
    from .params import inertia_of

    p = apply_overrides(params_from_config(config), sc.vehicle)
    from .scenarios import LIBRARY
    hint = ("; the library scenarios seat people by the demo car's seat names (driver, passenger, "
            "rear_left, rear_center, rear_right): give a scenario .toml whose [load] occupants use "
            "this config's seats") if sc.name in LIBRARY else ""
    try:
        inertia_of(p, sc.load)
    except KeyError as e:
        raise ValueError(f"load: {e.args[0]}{hint}") from None
    for i, m in enumerate(sc.drive):
        occ = getattr(m, "occupants", None)
        if occ:
            try:
                inertia_of(p, replace(sc.load, occupants=occ))
            except KeyError as e:
                raise ValueError(f"drive[{i}] ({m.kind}): {e.args[0]}{hint}") from None


def _streams(seed: int):
    """Independent, reproducible random streams (driver, sensors) for a seed."""
    ss = np.random.SeedSequence(seed)
    drv, sens = ss.spawn(2)
    return ss, np.random.default_rng(drv), sens


def prepare(scenario: Scenario | str, seed: int, duration_s: Optional[float], config, dt: float):
    """What every simulation of ``scenario`` starts from: the scenario, the loaded config, the
    truth parameters (config + scenario overrides), the seed's random streams, the duration and the
    driver model (with its controllers, on the config's nominal vehicle).
    Returns ``(scenario, config, params, seed_sequence, duration_s, driver)``."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    cfg = config if config is not None and not isinstance(config, (str, Path)) else load_config(
        config or default_config())
    p = apply_overrides(params_from_config(cfg), sc.vehicle)
    v = cfg.vehicle
    nominal = NominalVehicle(mass_kg=v.mass_kg, wheelbase_m=v.wheelbase_m, wheel_radius_m=v.wheel_radius_m,
                             gear_front=v.gear_ratio_front, gear_rear=v.gear_ratio_rear,
                             steering_ratio=v.steering_ratio, drag_area_m2=0.3 * v.frontal_area_m2)
    ss, rng_drv, _ = _streams(seed)
    dur = float(duration_s if duration_s is not None else sc.duration_s)
    ctl = Controllers(p, nominal, rng_drv, dt=dt * 10)
    return sc, cfg, p, ss, dur, DriverModel(sc, ctl, rng_drv, t_end=dur)


def run_scenario(scenario: Scenario | str, seed: int = 0, duration_s: Optional[float] = None,
                 config=None, dt: float = 0.001,
                 progress: Optional[Callable[[float], None]] = None) -> SimRun:
    sc, cfg, p, ss, dur, drv = prepare(scenario, seed, duration_s, config, dt)
    init = InitialState(v_x=sc.init_speed_kmh / 3.6)
    out = simulate(p, sc.road, drv, dur, sc.load, dt=dt, init=init,
                   wind_east_north=tuple(sc.wind_east_north_mps), progress=progress)
    drv.finish(dur)
    return SimRun(sc, seed, dur, p, cfg, out, drv.ctx.excitations, drv.ctx.log, ss)
