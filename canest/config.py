"""The canest configuration: a TOML file validated by pydantic v2.

Shape (a contract: other tools write configs like this)::

    [vehicle]            geometry, nominal mass/inertia (priors), gear ratios, seats
    [dbc]                files = [...]  (paths relative to the config file)
    [signals]            role = "MESSAGE.SIGNAL" or {signal=, unit=, scale=, offset=}

Loading resolves everything a run needs and fails early with an error that names the file, the
key and what was expected: unknown roles, signals missing from the DBC, unknown or mismatched units,
wrong types.
"""
from __future__ import annotations

import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Mapping, Optional, Union

from pydantic import (BaseModel, ConfigDict, Field, StrictBool, ValidationError, create_model,
                      field_validator)

from . import units as U
from .errors import CanestError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(CanestError, ValueError):
    """A config file is wrong; the message names the file, the key and what was expected."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Seat(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_]+$")
    x_m: float = Field(description="longitudinal position behind the front axle, m")
    y_m: float = Field(description="lateral position, left positive, m")
    occupant_mass_kg: float = Field(75.0, gt=0, description="mass assumed for an occupant here")


class Vehicle(_Strict):
    id: str = Field(min_length=1)
    wheelbase_m: float = Field(gt=0)
    track_width_m: float = Field(gt=0)
    wheel_radius_m: float = Field(gt=0)
    cog_height_m: float = Field(gt=0)
    mass_kg: float = Field(gt=0)
    cog_to_front_axle_m: float = Field(gt=0)
    yaw_inertia_kgm2: float = Field(gt=0)
    frontal_area_m2: float = Field(gt=0)
    gear_ratio_front: float = Field(gt=0)
    gear_ratio_rear: float = Field(gt=0)
    steering_ratio: float = Field(gt=0)
    wheel_inertia_kgm2: float = Field(1.2, gt=0, description="rotational inertia of one wheel "
                                      "with its share of the driveline, kg·m²")
    seats: list[Seat] = Field(default_factory=list)

    @field_validator("seats")
    @classmethod
    def _unique_seats(cls, seats: list[Seat]) -> list[Seat]:
        names = [s.name for s in seats]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"duplicate seat name(s): {', '.join(sorted(dup))}")
        return seats


class DbcFile(_Strict):
    path: str
    channels: Optional[list[str]] = Field(None, description="bus channels this DBC applies to; "
                                          "default: every channel")
    checksum: str = Field("auto", description="checksum algorithm for CHECKSUM/CRC signals: "
                          "'auto' (DBC attribute CanestChecksum, else detected from the traffic), "
                          "an algorithm name, or 'none'")
    strict: bool = Field(True, description="cantools strict loading (overlapping signals fail)")


class Dbc(_Strict):
    files: list[Union[str, DbcFile]] = Field(min_length=1)
    timeout_cycles: float = Field(5.0, gt=0, description="a message is stale after this many "
                                  "GenMsgCycleTime periods")
    default_timeout_s: float = Field(1.0, gt=0, description="staleness timeout for messages "
                                     "without GenMsgCycleTime")
    check_counters: bool = True


class SignalMap(_Strict):
    signal: str = Field(pattern=r"^[^.]+\.[^.]+$", description="MESSAGE.SIGNAL")
    unit: Optional[str] = None
    scale: float = 1.0
    offset: float = 0.0
    channel: Optional[str] = None
    timeout_s: Optional[float] = Field(None, gt=0)


class Gateway(_Strict):
    """``[gateway]``: CAN output of the estimates (see docs/gateway.md). Sends nothing by default."""

    # strict booleans: a string such as listen_only = "no" must not silently turn transmission on
    enabled: StrictBool = Field(False, description="global enable of CAN transmission")
    listen_only: StrictBool = Field(True, description="never transmit (the default); set false to send")
    channel: Optional[str] = Field(None, description="bus channel to transmit on; default: the "
                                   "first channel of canest run")
    dbc: Optional[str] = Field(None, description="output DBC (relative to the config file); "
                               "default: the shipped dbc/canest.dbc")
    messages: Optional[list[str]] = Field(None, description="output messages enabled for TX "
                                          "(names in the output DBC); default: every message "
                                          "except CANEST_EXCITATION_REQ")
    actuation: StrictBool = Field(False, description="allow CANEST_EXCITATION_REQ (actuation requests)")
    stale_cycles: float = Field(5.0, gt=0, description="an estimate not refreshed for this many "
                                "cycle times of its message is sent as invalid")
    min_interval_fraction: float = Field(0.5, gt=0, le=1.0, description="rate limit: frames of one "
                                         "ID at least this fraction of its GenMsgCycleTime apart")
    max_burst: int = Field(2, ge=1, le=16, description="rate limit: at most this many frames of one "
                           "ID in any window of one cycle time")
    min_period_s: float = Field(0.01, ge=0.001, description="rate cap: no output message more often "
                                "than this; a shorter GenMsgCycleTime is raised to it, with a warning")
    message_min_period_s: dict[str, Annotated[float, Field(ge=0.001)]] = Field(
        default_factory=dict, description="rate cap per output message (by name), instead of min_period_s")


class Daemon(_Strict):
    """``[daemon]``: the ``canest run`` loop (MCAP rotation, disk floor, reconnects, status)."""

    rotate_size_mb: float = Field(256.0, gt=0, description="start a new MCAP file beyond this size")
    rotate_interval_s: float = Field(3600.0, gt=0, description="start a new MCAP file after this long")
    min_free_mb: float = Field(512.0, ge=0, description="delete the oldest logs while free space "
                               "on the log disk is below this")
    max_total_mb: Optional[float] = Field(None, gt=0, description="also keep the logs' total under this")
    flush_interval_s: float = Field(0.5, gt=0, le=5.0, description="MCAP flush period (bounds a kill -9 loss)")
    status_interval_s: float = Field(1.0, gt=0, description="status line (log + MCAP) period")
    reconnect_initial_s: float = Field(0.25, gt=0, description="first retry delay of a lost bus")
    reconnect_max_s: float = Field(5.0, gt=0, description="retry delay cap (exponential backoff)")
    persist_interval_s: float = Field(30.0, gt=0, description="save learned parameters this often")
    persist_min_interval_s: float = Field(10.0, ge=0, description="a significant change of a learned "
                                          "parameter (moved by more than its std, or its valid flag "
                                          "changed) saves early, but not sooner than this after the "
                                          "last save (an SD card is not worn)")
    tick_hz: float = Field(100.0, gt=0, le=1000.0, description="estimator tick rate")
    write_signals: bool = Field(True, description="log decoded signals to the MCAP, not just frames")
    status_file: Optional[str] = Field(None, description="JSON status file read by canest status; "
                                       "default: status.json in the log directory")
    gil_switch_interval_s: float = Field(0.0005, gt=0, le=0.1, description="sys.setswitchinterval "
                                         "of the daemon (latency between reader and main threads)")
    rt_priority: Optional[int] = Field(None, ge=0, le=99, description="SCHED_FIFO priority of the "
                                       "frame path (unset: $CANEST_RT_PRIORITY or 0; 0: normal "
                                       "scheduling; N: the frame thread at N, tick/gateway/shipper "
                                       "at N-1; needs CAP_SYS_NICE or LimitRTPRIO; not on a single "
                                       "slow core)")
    foxglove: Optional[str] = Field(None, description="[HOST:]PORT: serve the live signals and "
                                    "estimates to the Foxglove app (foxglove-sdk's WebSocket "
                                    "server; host 127.0.0.1 unless given); unset: off")

    @field_validator("foxglove")
    @classmethod
    def _address(cls, v: Optional[str]) -> Optional[str]:
        if v is not None:
            from .io.foxglove_live import parse_address
            parse_address(v)   # ValueError: the config error names the key
        return v


class Planner(_Strict):
    """``[planner]``: the excitation planner (:mod:`canest.control.planner`, docs/friction.md).

    It always computes and logs its plan; the request reaches the bus only when ``[gateway]``
    enables actuation. Angles rad, rates rad/s, speeds m/s, pressures Pa, torques N·m at the
    motor shaft, slips as ratios."""

    enabled: StrictBool = Field(True, description="plan excitations (False: always IDLE, request 0)")
    # --- entry gates (all must hold for arm_s before the ramp starts) ---
    arm_s: float = Field(2.0, ge=0.0, le=30.0, description="all gates hold this long (ARMED) before the ramp")
    min_speed_mps: float = Field(8.0, gt=0, description="speed window, lower end")
    max_speed_mps: float = Field(22.0, gt=0, description="speed window, upper end")
    max_steering_wheel_angle_rad: float = Field(0.08, gt=0, description="straight driving: |steering wheel angle|")
    max_yaw_rate_rad_s: float = Field(0.03, gt=0, description="straight driving: |yaw rate|")
    max_lateral_accel_mps2: float = Field(0.6, gt=0, description="straight driving: |a_y|")
    max_long_accel_mps2: float = Field(0.6, gt=0, description="near-constant speed when arming: |a_x − bias|")
    max_accel_pedal: float = Field(0.4, ge=0, le=1.0, description="small driver input: accelerator (0..1)")
    max_accel_pedal_change: float = Field(0.15, gt=0, le=1.0, description="abort: accelerator moved this much "
                                          "since arming")
    max_brake_pressure_pa: float = Field(1.0e5, ge=0, description="small driver input: any wheel's brake pressure")
    max_pitch_rate_rad_s: float = Field(0.0006, gt=0, description="steady grade: |recent mean pitch rate| "
                                        "(τ 0.5 s; a grade change reads as acceleration in the ramp's "
                                        "velocity); when pitch_rate is mapped")
    max_signal_age_s: float = Field(0.1, gt=0, description="fresh signals: every input refreshed within this")
    refresh_time_s: float = Field(60.0, ge=0, description="friction known recently here: a valid estimate "
                                  "younger than this …")
    refresh_distance_m: float = Field(500.0, ge=0, description="… and nearer than this (travelled) blocks a new one")
    cooldown_s: float = Field(5.0, ge=0, description="after DONE or ABORT, wait this long")
    # --- the plan (CRLB, sec. 3.6.2) ---
    target_std_mu: float = Field(0.006, gt=0, description="CRLB std of μ the planned ramp must reach (at "
                                 "μ̂ = mu_prior: on a slippery road the slip limit ends it at ≈ μ/μ̂ of its samples)")
    mu_prior: float = Field(1.0, gt=0, le=2.0, description="μ assumed before any estimate (the high end: "
                            "the slip limit ends the ramp early on a slippery road)")
    slip_stiffness_per_load: float = Field(15.0, gt=0, description="prior C / F_z of an axle before any estimate")
    force_noise_var_n2: float = Field(8500.0, gt=0, description="σ² of the axle force (CRLB)")
    min_utilization: float = Field(0.8, gt=0, lt=1.0, description="smallest planned peak |F_x|/(μ F_z) "
                                   "(below ≈ 0.7 the fitted μ is outside ±0.05 too often, docs/friction.md)")
    max_utilization: float = Field(0.9, gt=0, lt=1.0, description="largest planned peak |F_x|/(μ F_z)")
    min_ramp_s: float = Field(1.5, gt=0, description="shortest ramp")
    max_ramp_s: float = Field(6.0, gt=0, description="longest ramp")
    max_front_torque_nm: float = Field(300.0, gt=0, description="largest front request (shaft)")
    max_rear_torque_nm: float = Field(300.0, gt=0, description="largest |rear request| (shaft, regen)")
    max_ramp_rate_nms: float = Field(150.0, gt=0, description="fastest front torque ramp, N·m/s")
    max_front_power_w: float = Field(150e3, gt=0, description="front motor power available for the ramp")
    max_rear_power_w: float = Field(100e3, gt=0, description="rear motor regeneration power available to "
                                    "hold the speed")
    rear_brake_hold: StrictBool = Field(True, description="hold with the rear friction brakes "
                                        "(BRAKE_REQ_REAR_BAR) when the rear motor's regeneration limits "
                                        "cap the plan")
    max_rear_brake_pa: float = Field(120e5, gt=0, description="largest rear brake line pressure requested")
    rear_brake_gain_nm_per_pa: float = Field(1.2e-4, gt=0, description="a rear wheel's brake torque per line "
                                             "pressure before brake_torque learned it (brake_gain_rl/rr)")
    understeer_gradient: float = Field(0.002, ge=0, description="K of δ = (L + K v²) κ: the yaw rate the "
                                       "driver's steering asks for, r_ref = v δ / (L + K v²)")
    ramp_down_s: float = Field(0.5, gt=0, description="DONE: torque back to zero over this")
    # --- abort conditions (during RAMP and DONE; each aborts at once) ---
    target_slip: float = Field(0.075, gt=0, description="front slip that ends the ramp (DONE): the tyre is "
                               "well into its nonlinear range")
    tcs_slip_threshold: float = Field(0.08, gt=0, description="the car's traction control intervenes when "
                                      "a driven wheel's slip exceeds this (ratio) …")
    tcs_min_slip_speed_mps: float = Field(0.8, ge=0, description="… and its slip speed ωR − v this (m/s): the "
                                          "ramp ends before either")
    tcs_slip_margin: float = Field(0.005, ge=0, description="the ramp ends when the highest front wheel slip, "
                                   "extrapolated slip_lead_s ahead, reaches the TCS threshold less this")
    slip_lead_s: float = Field(0.06, ge=0, description="look-ahead of that wheel slip (its rate over the "
                                "last 0.1 s): the signals' delay and the ramp-down's reaction")
    max_slip: float = Field(0.12, gt=0, description="abort: front slip beyond this")
    max_rear_slip: float = Field(0.15, gt=0, description="abort: rear (holding) slip beyond −this")
    max_speed_change_mps: float = Field(1.0, gt=0, description="abort: speed moved this much since the ramp began")
    max_lateral_deviation_m: float = Field(0.5, gt=0, description="abort: lateral drift from the path "
                                           "the driver steers (∫∫ v (r − r_ref))")
    max_heading_change_rad: float = Field(0.05, gt=0, description="abort: heading change the driver did "
                                          "not steer (∫ (r − r_ref) dt) since the ramp start")
    max_grade_change_rad: float = Field(0.002, gt=0, description="abort: pitch (∫ pitch rate, its mean "
                                        "before the ramp removed) since the ramp start; when pitch_rate is mapped")
    abort_hold_s: float = Field(0.1, ge=0, description="REQ_ABORT stays set this long after an abort")

    @field_validator("max_speed_mps")
    @classmethod
    def _window(cls, v, info):
        lo = info.data.get("min_speed_mps")
        if lo is not None and v <= lo:
            raise ValueError(f"must be above min_speed_mps ({lo})")
        return v


class State(_Strict):
    """``[state]``: where the learned parameters persist (:mod:`canest.estimators.persistence`)."""

    path: Optional[str] = Field(None, min_length=1, description="learned-parameter file (relative to "
                                "the config file); default: $CANEST_STATE, else "
                                "~/.local/state/canest/params.json")


class Config(_Strict):
    vehicle: Vehicle
    dbc: Dbc
    signals: dict[str, Union[str, SignalMap]] = Field(default_factory=dict)
    estimators: dict[str, Any] = Field(default_factory=dict)
    gateway: Gateway = Field(default_factory=Gateway)
    daemon: Daemon = Field(default_factory=Daemon)
    planner: Planner = Field(default_factory=Planner)
    state: State = Field(default_factory=State)


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RoleBinding:
    """A role resolved against the DBC: where its value comes from and how it becomes SI."""

    role: str
    message: str
    signal: str
    channel: Optional[str]
    unit: str          # unit the DBC value is in
    factor: float      # SI = (raw_value * factor) [/ wheel_radius] * scale + offset
    per_radius: bool
    scale: float
    offset: float
    timeout_s: Optional[float]
    dimension: str

    def to_si(self, value, wheel_radius_m: float):
        v = value * self.factor
        if self.per_radius:
            v = v / wheel_radius_m
        return v * self.scale + self.offset


@dataclass
class LoadedConfig:
    """A validated config with its DBCs compiled and every role resolved."""

    path: Optional[Path]
    model: Config
    compiled: list[Any]                  # CompiledDbc per entry of ``dbc_files``
    dbc_files: list[DbcFile]
    roles: dict[str, RoleBinding] = field(default_factory=dict)

    @property
    def vehicle(self) -> Vehicle:
        return self.model.vehicle

    @property
    def databases(self) -> list[Any]:
        """The cantools Database per entry of ``dbc_files``, parsed on first use where the
        compiled DBC came from the cache (:mod:`canest.decode.dbc_cache`; its log messages were
        logged when the config loaded)."""
        from .decode.dbc_cache import captured_logs

        for c in self.compiled:
            if c.database is None:
                with captured_logs():
                    c.database = load_dbc(c.path, strict=c.strict)
        return [c.database for c in self.compiled]


def _fmt_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _explain(e: ValidationError, source: str, prefix: tuple[str, ...] = ()) -> ConfigError:
    """One line: ``FILE: invalid config: KEY: what was expected (got X); KEY2: ...`` (the keys
    under ``prefix`` when ``e`` is a table's)."""
    errors = []
    for err in e.errors():
        loc = prefix + tuple(p for p in err["loc"] if p not in ("str", "SignalMap", "DbcFile")
                             and not (isinstance(p, str) and p.startswith(("union[", "function-"))))
        errors.append((loc, err))
    lines = []
    for loc, err in errors:
        # a ``"MESSAGE.SIGNAL" | {table}`` union reports its string branch as well; when the
        # table branch has a finer error under the same key, that one says what is wrong
        if err["type"] in ("string_type", "model_type", "dict_type") and any(
                len(other) > len(loc) and other[:len(loc)] == loc for other, _ in errors):
            continue
        msg = err["msg"]
        if err["type"] == "string_type" and any(o == loc and x["type"] in ("model_type", "dict_type")
                                                for o, x in errors) and loc[:1] == ("signals",):
            msg = 'expected "MESSAGE.SIGNAL" or a table {signal = "MESSAGE.SIGNAL", unit = ...}'
        elif err["type"] in ("model_type", "dict_type") and any(
                o == loc and x["type"] == "string_type" for o, x in errors) and loc[:1] == ("signals",):
            continue
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not part of the config schema)"
        elif err["type"] == "missing":
            msg = "required key is missing"
        inp = err.get("input")
        got = "" if err["type"] in ("missing",) or isinstance(inp, dict) else f" (got {inp!r})"
        lines.append(f"{_fmt_loc(loc)}: {msg}{got}")
    # pydantic reports each union branch; keep lines unique, in order
    seen, uniq = set(), []
    for ln in lines:
        if ln not in seen:
            seen.add(ln)
            uniq.append(ln)
    return ConfigError(f"{source}: invalid config: " + "; ".join(uniq))


# ---- options tables: [planner], [estimators.<name>] ------------------------------------------
_OPTION_MODELS: dict[tuple[str, int], type[BaseModel]] = {}


def option_model(name: str, defaults: Mapping[str, Any]) -> type[BaseModel]:
    """A strict model of one options table, each key typed by its default (a float also takes an
    integer; a tuple default takes a TOML array of its elements' type)."""
    key = (name, id(defaults))
    model = _OPTION_MODELS.get(key)
    if model is None:
        fields: dict[str, Any] = {}
        for k, v in defaults.items():
            if isinstance(v, tuple):
                elem = type(v[0]) if v else Any
                fields[k] = (tuple[elem, ...], Field(v, strict=False))
            else:
                fields[k] = (type(v) if v is not None else Any, v)
        model = _OPTION_MODELS[key] = create_model(
            name, __config__=ConfigDict(extra="forbid", frozen=True, strict=True), **fields)
    return model


def section_table(loaded_config: Any, section: tuple[str, ...]) -> Any:
    """The table at ``section`` of a config (a model, a dict), or None when it is absent."""
    table: Any = getattr(loaded_config, "model", loaded_config)
    for part in section:
        table = table.get(part) if isinstance(table, Mapping) else getattr(table, part, None)
        if table is None:
            break
    return table


def section_options(loaded_config: Any, section: tuple[str, ...], model: type[BaseModel],
                    overrides: Optional[Mapping[str, Any]] = None) -> BaseModel:
    """The options table at ``section`` of a config (its defaults when the config or the table is
    absent) validated by ``model``, with ``overrides`` (code, tests) applied over it; a wrong key
    or type is one :class:`ConfigError` line naming ``section.key``. A table the config holds
    validated by ``model`` already (``[planner]``) is returned as it is when nothing overrides it."""
    table = section_table(loaded_config, section)
    if not overrides and isinstance(table, model):
        return table
    user = table.model_dump() if isinstance(table, BaseModel) else dict(table or {})
    try:
        return model(**{**user, **dict(overrides or {})})
    except ValidationError as e:
        src = getattr(loaded_config, "path", None) or "<config>"
        raise _explain(e, str(src), prefix=section) from None


def load_dbc(path: Union[str, Path], strict: bool = True):
    """Parse a DBC (or any cantools format) file; errors name the file. A DBC refused only for
    value tables or types of signals it does not define loads without them, with a warning per
    line (:mod:`canest.dbc_orphans`)."""
    import cantools

    from .dbc_orphans import load_without_orphans

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: DBC file not found")
    try:
        try:
            return cantools.database.load_file(str(p), strict=strict)
        except Exception as e:  # noqa: BLE001 - statements about signals that do not exist
            return load_without_orphans(p, e, strict)
    except Exception as e:  # cantools raises several types (ParseError, UnsupportedDatabaseFormat…)
        msg = str(e).strip().splitlines()
        raise ConfigError(f"{p}: cannot load DBC: {msg[0] if msg else type(e).__name__}"
                          + ("" if strict else "") ) from e


def parse_config(data: dict, source: str = "<config>", base_dir: Optional[Path] = None,
                 path: Optional[Path] = None) -> LoadedConfig:
    try:
        model = Config.model_validate(data)
    except ValidationError as e:
        raise _explain(e, source) from None
    from .decode.dbc_cache import load as load_compiled

    base = base_dir or Path(".")
    files: list[DbcFile] = []
    dbs = []
    for i, f in enumerate(model.dbc.files):
        df = DbcFile(path=f) if isinstance(f, str) else f
        p = Path(df.path)
        if not p.is_absolute():
            p = (base / p).resolve()
        if not p.is_file():
            raise ConfigError(f"{source}: dbc.files[{i}]: DBC file not found: {p}")
        try:
            db = load_compiled(p, df.strict, lambda path, strict: load_dbc(path, strict=strict))
        except ConfigError as e:
            hint = "" if not df.strict else " (set strict = false for DBCs with overlapping signals)"
            raise ConfigError(f"{source}: dbc.files[{i}]: {e}{hint}") from None
        df = df.model_copy(update={"path": str(p)})
        files.append(df)
        dbs.append(db)
    loaded = LoadedConfig(path=path, model=model, compiled=dbs, dbc_files=files)
    seat_names = {s.name for s in model.vehicle.seats}
    for role, spec in model.signals.items():
        loaded.roles[role] = _bind_role(role, spec, loaded, seat_names, source)
    return loaded


def _bind_role(role: str, spec, loaded: LoadedConfig, seat_names: set[str], source: str) -> RoleBinding:
    key = f"signals.{role}"
    dim = U.role_dimension(role)
    if dim is None:
        known = ", ".join(sorted(U.ROLES)) + ", seatbelt_<seat>"
        raise ConfigError(f"{source}: {key}: unknown role {role!r} (expected one of: {known})")
    if role.startswith(U.SEATBELT_PREFIX) and role not in U.ROLES:
        seat = role[len(U.SEATBELT_PREFIX):]
        if seat_names and seat not in seat_names:
            raise ConfigError(f"{source}: {key}: no seat named {seat!r} in vehicle.seats "
                              f"(seats: {', '.join(sorted(seat_names))})")
    if isinstance(spec, str) and (spec.count(".") != 1 or spec.startswith(".") or spec.endswith(".")):
        raise ConfigError(f"{source}: {key}: expected \"MESSAGE.SIGNAL\", got {spec!r}")
    sm = SignalMap(signal=spec) if isinstance(spec, str) else spec
    msg_name, sig_name = sm.signal.split(".")
    found = None
    for db, df in zip(loaded.compiled, loaded.dbc_files):
        if sm.channel and df.channels and sm.channel not in df.channels:
            continue
        try:
            m = db.message_by_name(msg_name)
        except KeyError:
            continue
        try:
            s = m.signal_by_name(sig_name)
        except KeyError:
            names = ", ".join(x.name for x in m.declared_signals)
            raise ConfigError(f"{source}: {key}: message {msg_name} in {df.path} has no signal "
                              f"{sig_name!r} (signals: {names})") from None
        found = (m, s, df)
        break
    if found is None:
        files = ", ".join(d.path for d in loaded.dbc_files)
        raise ConfigError(f"{source}: {key}: message {msg_name!r} not found in {files}")
    m, s, df = found
    dbc_unit = (s.unit or "").strip()
    unit = sm.unit if sm.unit is not None else dbc_unit
    if dim in ("bool", "enum", "latlon", "fraction") and sm.unit is None:
        unit = {"latlon": "deg", "fraction": "%" if dbc_unit == "%" else ""}.get(dim, "")
    conv = U.si_factor(dim, unit)
    if conv is None:
        if sm.unit is None and dim not in ("bool", "enum"):
            # DBC unit unknown to canest: assume it is already SI, but say so when it is not empty
            if dbc_unit and U.find_unit(dbc_unit) is not None:
                raise ConfigError(
                    f"{source}: {key}: DBC unit {dbc_unit!r} of {m.name}.{s.name} does not fit role "
                    f"{role} ({dim}); expected one of {', '.join(U.allowed_units(dim))}")
            if dbc_unit:
                logging.getLogger("canest.config").warning(
                    "%s: %s: DBC unit %r of %s.%s is not one canest knows; taking the value as SI "
                    "for role %s (%s) — set %s.unit to one of %s to convert it",
                    source, key, dbc_unit, m.name, s.name, role, dim, key,
                    ", ".join(U.allowed_units(dim)))
            conv = (1.0, False)
        elif dim in ("bool", "enum"):
            conv = (1.0, False)
        else:
            raise ConfigError(f"{source}: {key}.unit: unit {unit!r} does not fit role {role} ({dim}); "
                              f"expected one of {', '.join(U.allowed_units(dim))}")
    if sm.unit is not None and dbc_unit and dim not in ("bool", "enum", "latlon"):
        dbc_dim = U.find_unit(dbc_unit)
        cfg_dim = U.find_unit(sm.unit)
        if dbc_dim and cfg_dim and dbc_dim[0] != cfg_dim[0] and not (
                dim == "angular_velocity" and {dbc_dim[0], cfg_dim[0]} <= {"velocity", "angular_velocity"}):
            raise ConfigError(f"{source}: {key}.unit: {sm.unit!r} contradicts the DBC unit "
                              f"{dbc_unit!r} of {m.name}.{s.name}")
    factor, per_radius = conv
    for name, v in (("scale", sm.scale), ("offset", sm.offset)):
        if not math.isfinite(v):
            raise ConfigError(f"{source}: {key}.{name}: must be a finite number, got {v!r}")
    channel = sm.channel
    return RoleBinding(role=role, message=m.name, signal=s.name, channel=channel, unit=unit,
                       factor=factor, per_radius=per_radius, scale=sm.scale, offset=sm.offset,
                       timeout_s=sm.timeout_s, dimension=dim)


def load_config(path: Union[str, Path]) -> LoadedConfig:
    """Read, validate and resolve a config file. Raises :class:`ConfigError`."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: config file not found")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: TOML syntax error: {e}") from None
    return parse_config(data, source=str(p), base_dir=p.parent, path=p)


def config_from_dbc(dbc_paths: list[Union[str, Path]], strict: bool = False) -> LoadedConfig:
    """A minimal config for tools that only decode (``canest decode --dbc``): no roles."""
    data = {
        "vehicle": dict(id="adhoc", wheelbase_m=2.7, track_width_m=1.6, wheel_radius_m=0.33,
                        cog_height_m=0.55, mass_kg=1800.0, cog_to_front_axle_m=1.3,
                        yaw_inertia_kgm2=3000.0, frontal_area_m2=2.3, gear_ratio_front=9.0,
                        gear_ratio_rear=9.0, steering_ratio=15.0),
        "dbc": {"files": [{"path": str(Path(p).resolve()), "strict": strict} for p in dbc_paths]},
    }
    return parse_config(data, source="--dbc")
