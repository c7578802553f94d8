"""Simulation scenarios: strict models of ``configs/scenarios/<name>.toml`` and their loader.

A scenario says what the instruments do (scripted waypoints, a replay of recorded EndoVis motion or
a CSV of 3-D tip paths), which point the camera must keep in view (one tip or the virtual point of
two tips and the target), the surgical targets, and which plant disturbances are on and how large.
Frames: ``camera_home`` is the camera optical frame at the start pose (z along the optical axis,
x right, y down), ``base`` the robot base. Units are in the key names.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationError, model_validator

from lapctl.config.load import load_config, validation_problems
from lapctl.config.models import (
    LapctlConfig,
    NonNegFloat,
    PositiveFloat,
    Strict,
    Vec3,
)
from lapctl.exceptions import ConfigError
from lapctl.resources import configs_dir, resolve_ref

ENDOVIS_ENV = "LAPCTL_ENDOVIS_DIR"
# The EndoVis'15 tracks lapctl carries (configs/scenarios/data/endovis15-pose, MIT licence).
ENDOVIS_PACKAGED = "lapctl:scenarios/data/endovis15-pose"

Frame = Literal["camera_home", "base"]
Probability01 = Annotated[float, Field(ge=0.0, le=1.0)]
ToolId = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]+$")]


# --------------------------------------------------------------------------- instruments


class Waypoint(Strict):
    """One scripted target of an instrument tip: reach ``p_m``, then stay ``dwell_s``.

    ``target`` names the surgical target this leg heads for (it becomes the current target when the
    leg starts, in phase "transit", and phase "work" during the dwell); only the tracked tool's
    waypoints set the target. ``speed_m_s`` overrides the instrument's mean speed for this leg.
    """

    p_m: Vec3
    dwell_s: NonNegFloat = 0.0
    target: str | None = None
    speed_m_s: PositiveFloat | None = None


class Jitter(Strict):
    """Hand motion while dwelling (suturing): a sum of sinusoids per axis [m, Hz].

    ``amplitude_m`` is the standard deviation per axis of the jitter displacement.
    """

    amplitude_m: NonNegFloat = 0.0
    frequency_min_hz: PositiveFloat = 0.5
    frequency_max_hz: PositiveFloat = 2.5
    components: Annotated[int, Field(ge=1, le=32)] = 6
    ramp_s: NonNegFloat = 0.3

    @model_validator(mode="after")
    def _check(self) -> Jitter:
        if self.frequency_max_hz < self.frequency_min_hz:
            raise ValueError("frequency_max_hz must not be below frequency_min_hz")
        return self


class ScriptedInstrument(Strict):
    """Tip path through ``waypoints`` (L0..Ln), minimum-jerk legs at a mean speed [m/s].

    The tip starts at the first waypoint (t = 0), dwells there, then moves leg by leg; after the last
    dwell it stays. Jitter is added during dwells only.
    """

    kind: Literal["scripted"]
    id: ToolId
    frame: Frame = "camera_home"
    speed_m_s: PositiveFloat
    waypoints: Annotated[list[Waypoint], Field(min_length=1)]
    jitter: Jitter = Jitter()


class EndoVisInstrument(Strict):
    """Real recorded 2-D instrument motion (EndoVis'15 pose labels), back-projected to 3-D.

    ``data_path``: the packaged tracks (``train<N>.csv``, see
    ``configs/scenarios/data/endovis15-pose/README.md``), the original dataset directory (holding
    ``train_labels/``), a labels directory, or one ``train<N>_labels.json`` / ``train<N>.csv`` file;
    absolute, relative to the scenario file, or ``"lapctl:<path>"``. Unset: the environment variable
    ``LAPCTL_ENDOVIS_DIR``, else the packaged tracks.
    ``time_scale`` > 1 plays the recording faster. ``start_s`` skips into the labelled part.
    """

    kind: Literal["endovis"]
    id: ToolId
    data_path: Path | None = None
    sequence: Annotated[int, Field(ge=1, le=99)] = 1
    tool: str = "tool1"
    point: Literal["HeadPoint", "clasper_mean", "ShaftPoint", "EndPoint", "TrackedPoint"] = (
        "HeadPoint"
    )
    working_depth_m: PositiveFloat = 0.08
    time_scale: PositiveFloat = 1.0
    start_s: NonNegFloat = 0.0
    source_fps: PositiveFloat = 25.0
    source_size_px: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]] = (720, 576)
    # Pixel scale from the source image to ours about the principal points; unset: width ratio.
    pixel_scale: PositiveFloat | None = None


class CsvInstrument(Strict):
    """3-D tip path from a CSV with columns ``t_s, tool, x_m, y_m, z_m`` (linear interpolation).

    ``path`` is absolute or relative to the scenario file; ``tool`` selects the rows (default: id).
    """

    kind: Literal["csv"]
    id: ToolId
    path: Path
    tool: str | None = None
    frame: Frame = "base"
    time_scale: PositiveFloat = 1.0


Instrument = Annotated[
    ScriptedInstrument | EndoVisInstrument | CsvInstrument, Field(discriminator="kind")
]


# --------------------------------------------------------------------------- targets, tracking


class TargetSpec(Strict):
    """A static surgical target (e.g. a lymph node) [m]."""

    id: ToolId
    p_m: Vec3
    frame: Frame = "camera_home"


class TrackedSpec(Strict):
    """The point the camera keeps in view (docs/method.md section 5).

    ``tip``: the tip of ``tip_id``. ``virtual``: ``p_v = sum w_j p_j + w_l p_l`` over the tips of
    ``tools`` (default: every instrument) and the current target; ``tip_id`` is the active tool
    whose image distance to the target sets ``w_l``.
    """

    mode: Literal["tip", "virtual"] = "tip"
    tip_id: ToolId = "tool1"
    tools: list[ToolId] = Field(default_factory=list)


# --------------------------------------------------------------------------- disturbances


class DHPerturbation(Strict):
    """True arm = nominal DH with every nonzero a, d, alpha scaled by ``1 + U(-rel, rel)``."""

    enabled: bool = True
    rel: NonNegFloat = 0.10


class Friction(Strict):
    """Joint friction on the realized velocity: ``sign(qd) max(|qd| - c, 0) (1 - viscous_ratio)``.

    ``coulomb_rad_s`` is a stiction dead band [rad/s], ``viscous_ratio`` the share of the velocity
    lost to viscous drag [-].
    """

    enabled: bool = True
    coulomb_rad_s: NonNegFloat = 0.005
    viscous_ratio: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.10


class CableElasticity(Strict):
    """First-order lag between the commanded and the realized joint velocity [s]."""

    enabled: bool = True
    time_constant_s: PositiveFloat = 0.05


class Payload(Strict):
    """Link deflection under the scope's weight: ``q_link = q_motor + compliance * tau_g(q)``.

    ``tau_g = J_v(p_camera)^T m g`` is the gravity torque of a point mass at the camera [N m]
    (base z up); the robot reports the motor side ``q_motor``.
    """

    enabled: bool = True
    mass_kg: NonNegFloat = 0.6
    compliance_rad_per_nm: NonNegFloat = 0.003


class ProcessNoise(Strict):
    """White joint-velocity execution noise, one draw per plant step, held over it [rad/s].

    ``only_while_moving``: a joint commanded to zero velocity gets none. A velocity-controlled
    servo integrates the command into its position set-point and holds it at rest, so a holder
    at standstill does not random-walk; the noise is execution noise of a moving joint.
    """

    enabled: bool = True
    joint_velocity_std_rad_s: NonNegFloat = 0.005
    only_while_moving: bool = True


class ImageNoise(Strict):
    """Keypoint noise: ``std_m`` at the working depth, i.e. ``std_px = f std_m / depth`` [m]."""

    enabled: bool = True
    std_m: NonNegFloat = 0.001


class Latency(Strict):
    """Delay from frame capture to its arrival at the controller [s]."""

    enabled: bool = True
    latency_s: NonNegFloat = 0.04


class Dropouts(Strict):
    """Missed detections per tool: a burst of ``burst_frames`` frames starts with ``probability``.

    The long-run share of dropped frames is ``p L / (p L + 1 - p)``.
    """

    enabled: bool = True
    probability: Probability01 = 0.02
    burst_frames: Annotated[int, Field(ge=1)] = 3


class HandEyeError(Strict):
    """The true camera sits off the calibrated ``camera_in_flange``: rotated by ``rotation_deg``
    about a random axis and shifted by ``translation_m`` in a random direction (one draw per
    seed). Off by default (the shipped scenarios have none); ``lapctl eval --sweep`` sizes it."""

    enabled: bool = False
    rotation_deg: NonNegFloat = 2.0
    translation_m: NonNegFloat = 0.003


class DepthBias(Strict):
    """Keypoint depths as reported are ``(1 + rel) d_true`` (a stereo scale error). Off by default."""

    enabled: bool = False
    rel: float = 0.10


class BodyWall(Strict):
    """The abdominal wall at the trocar: a lateral spring that pushes the shaft back toward the
    port's rest point, against the arm's joint compliance (lapctl/sim/trocar.py).

    Quasi-static: the shaft settles where the wall force ``k e`` (``e`` the lateral RCM error of
    the true shaft) balances the joint deflection ``dq = compliance J_p^T k e``, so the true pivot
    drifts by ``e`` while the arm fights the wall. Stiffness [N/m], compliance [rad/(N m)].
    """

    enabled: bool = True
    stiffness_n_per_m: NonNegFloat = 500.0
    compliance_rad_per_nm: NonNegFloat = 0.003


class Disturbances(Strict):
    """Every plant disturbance, each switchable and sized (all off in the nominal twin)."""

    dh_perturbation: DHPerturbation = DHPerturbation()
    friction: Friction = Friction()
    cable_elasticity: CableElasticity = CableElasticity()
    payload: Payload = Payload()
    process_noise: ProcessNoise = ProcessNoise()
    image_noise: ImageNoise = ImageNoise()
    latency: Latency = Latency()
    dropouts: Dropouts = Dropouts()
    hand_eye: HandEyeError = HandEyeError()
    depth_bias: DepthBias = DepthBias()
    body_wall: BodyWall = BodyWall()


class TrocarSpec(Strict):
    """The simulated port and what the controller knows of it.

    ``insertion_m``: the port is on the true shaft this far behind the lens at the start pose
    [m] when the config names no ``[robot.trocar]`` (else at the configured insertion).
    ``controller_point``: the trocar point the controller gets. ``config``: the config's
    ``p_in_base_m`` (in the default config the point 0.10 m behind the lens at ``q_home`` in the
    NOMINAL kinematics: a point taught at the start pose); ``calibrated``: what
    ``lapctl calibrate trocar`` gives a user, the least-squares point of ``calibration_pivots``
    joint states of the TRUE arm pivoted by hand about the true port, read through the
    nominal kinematics (encoder noise ``calibration_noise_rad``).
    ``force_sensor_std_n``: white noise per axis of the flange F/T sensor that reads the wall
    force [N] (``SimObservation.wall_force_in_flange_n``).
    """

    insertion_m: PositiveFloat = 0.10
    controller_point: Literal["config", "calibrated"] = "config"
    calibration_pivots: Annotated[int, Field(ge=10)] = 300
    calibration_noise_rad: NonNegFloat = 1e-4
    force_sensor_std_n: NonNegFloat = 0.0


class KinematicsSpec(Strict):
    """``in/instruments``: the instrument arms report their tips in ``base`` (as the controller's
    model knows it) at ``rate_hz``, measured ``latency_s`` before the report, with white position
    noise ``std_m`` per axis [m]. Off by default (a vision-only setup)."""

    enabled: bool = False
    rate_hz: PositiveFloat = 100.0
    latency_s: NonNegFloat = 0.0
    std_m: NonNegFloat = 0.0


class SensorSpec(Strict):
    """The camera as a keypoint source; ``frame_rate_hz`` unset = the config's camera rate."""

    frame_rate_hz: PositiveFloat | None = None


# --------------------------------------------------------------------------- scenario


class Scenario(Strict):
    """A closed-loop simulation scenario (docs/method.md section 8).

    ``config``: the base lapctl config, relative to the scenario file or ``"lapctl:<name>"`` (the
    loader makes it an absolute path). ``anchor = "view"`` places the
    scene so that the TRUE camera at the start pose sees exactly what the nominal model's camera
    would (with 10% DH error the true camera sits centimetres away, and a scene fixed in ``base``
    would start out of view); ``"absolute"`` takes base-frame coordinates literally in the true plant.
    ``duration_s`` unset = until the last instrument has finished its path.
    ``held_out``: motion nobody tuned to (issue 27): its figures are reported, never used to
    choose a default or a value (the ``heldout-*`` scenarios).
    """

    name: str = ""
    description: str = ""
    held_out: bool = False
    config: Path = Path("lapctl:default.toml")
    duration_s: PositiveFloat | None = None
    plant_substep_s: PositiveFloat = 0.001
    anchor: Literal["view", "absolute"] = "view"
    instruments: Annotated[list[Instrument], Field(min_length=1)]
    tracked: TrackedSpec = TrackedSpec()
    targets: list[TargetSpec] = Field(default_factory=list)
    initial_target: str | None = None
    disturbances: Disturbances = Disturbances()
    trocar: TrocarSpec = TrocarSpec()
    sensor: SensorSpec = SensorSpec()
    kinematics: KinematicsSpec = KinematicsSpec()
    # Directory of the scenario file (set by the loader; relative paths are resolved against it).
    source_dir: Path | None = None

    @model_validator(mode="after")
    def _check(self) -> Scenario:
        ids = [i.id for i in self.instruments]
        if len(set(ids)) != len(ids):
            raise ValueError(f"instrument ids repeat: {ids}")
        if self.tracked.tip_id not in ids:
            raise ValueError(f"tracked.tip_id {self.tracked.tip_id!r} is not an instrument {ids}")
        for t in self.tracked.tools:
            if t not in ids:
                raise ValueError(f"tracked.tools names {t!r}, not an instrument {ids}")
        target_ids = [t.id for t in self.targets]
        if len(set(target_ids)) != len(target_ids):
            raise ValueError(f"target ids repeat: {target_ids}")
        if self.initial_target is not None and self.initial_target not in target_ids:
            raise ValueError(f"initial_target {self.initial_target!r} is not a target {target_ids}")
        for inst in self.instruments:
            if isinstance(inst, ScriptedInstrument):
                for k, w in enumerate(inst.waypoints):
                    if w.target is not None and w.target not in target_ids:
                        raise ValueError(
                            f"instrument {inst.id} waypoint {k}: target {w.target!r} "
                            f"is not a target {target_ids}"
                        )
        return self

    @property
    def tracked_tools(self) -> list[str]:
        """Tool ids that enter the tracked point (virtual: ``tracked.tools`` or all)."""
        if self.tracked.mode == "tip":
            return [self.tracked.tip_id]
        return list(self.tracked.tools) or [i.id for i in self.instruments]

    def target_spec(self, target_id: str) -> TargetSpec:
        """The target named ``target_id``."""
        for t in self.targets:
            if t.id == target_id:
                return t
        raise KeyError(target_id)

    def resolve(self, path: str | Path) -> Path:
        """``path`` made absolute against the scenario file's directory (``lapctl:`` = packaged)."""
        return resolve_ref(path, self.source_dir)


# --------------------------------------------------------------------------- loading


def scenario_dirs() -> list[Path]:
    """Where scenario names are looked up: ``./configs/scenarios``, then the packaged ones."""
    out = [Path.cwd() / "configs" / "scenarios", configs_dir() / "scenarios"]
    seen: list[Path] = []
    for d in out:
        if d.resolve() not in [s.resolve() for s in seen]:
            seen.append(d)
    return seen


def available_scenarios() -> list[str]:
    """Names of the scenarios found in :func:`scenario_dirs`."""
    names: set[str] = set()
    for d in scenario_dirs():
        if d.is_dir():
            names.update(p.stem for p in d.glob("*.toml"))
    return sorted(names)


def find_scenario(name_or_path: str | Path) -> Path:
    """The file of a scenario: an existing path as given, else ``<dir>/<name>.toml``."""
    p = Path(name_or_path)
    looks_like_path = p.suffix == ".toml" or len(p.parts) > 1
    if p.is_file():
        return p
    if looks_like_path:
        raise ConfigError(f"scenario file {p} does not exist")
    tried = []
    for d in scenario_dirs():
        f = d / f"{p.name}.toml"
        tried.append(str(f))
        if f.is_file():
            return f
    raise ConfigError(
        f"unknown scenario {str(name_or_path)!r}; available: {', '.join(available_scenarios()) or '-'}"
        f" (looked for {', '.join(tried)})"
    )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by name (``configs/scenarios/<name>.toml``) or by file path.

    Relative paths inside (``config``, CSV and EndoVis data) resolve against the scenario file.
    Raises :class:`ConfigError` with the TOML path of every problem.
    """
    path = find_scenario(name_or_path).resolve()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read scenario {path}: {e.strerror}") from e
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e
    if "source_dir" in data:
        raise ConfigError(f"{path}: invalid", [("source_dir", "set by the loader, not the file")])
    data.setdefault("name", path.stem)
    data["source_dir"] = str(path.parent)
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as e:
        problems = validation_problems(e)
        raise ConfigError(f"{path}: {len(problems)} problem(s)", problems) from e
    return _resolve_paths(scn)


def _resolve_paths(scn: Scenario) -> Scenario:
    insts = []
    for inst in scn.instruments:
        if isinstance(inst, CsvInstrument):
            inst = inst.model_copy(update={"path": scn.resolve(inst.path)})
        elif isinstance(inst, EndoVisInstrument):
            if inst.data_path is None:
                env = os.environ.get(ENDOVIS_ENV)
                dp = Path(env).expanduser() if env else resolve_ref(ENDOVIS_PACKAGED, None)
            else:
                dp = scn.resolve(inst.data_path)
            inst = inst.model_copy(update={"data_path": dp})
        insts.append(inst)
    return scn.model_copy(update={"instruments": insts, "config": scn.resolve(scn.config)})


def load_scenario_config(scn: Scenario, override: str | Path | None = None) -> LapctlConfig:
    """The lapctl config a scenario runs with: ``override`` if given, else ``scn.config``.

    The estimator's tracked mode and tip follow the scenario (the scenario says what is tracked),
    and so do the instruments' kinematic latency and noise when the scenario has kinematics.
    """
    cfg = load_config(override if override is not None else scn.config)
    upd: dict[str, object] = {"tracked": scn.tracked.mode, "tip_id": scn.tracked.tip_id}
    if scn.tracked.mode == "virtual":
        upd["tools"] = scn.tracked_tools
    if scn.kinematics.enabled:
        # The deployment's config states its kinematics' latency and noise; here the scenario does.
        upd["instruments_latency_s"] = scn.kinematics.latency_s
        upd["instruments_std_m"] = max(scn.kinematics.std_m, 1e-4)
    est = cfg.estimator.model_copy(update=upd)
    return cfg.model_copy(update={"estimator": est})


def scenario_with(scn: Scenario, **updates: object) -> Scenario:
    """A validated copy of ``scn`` with top-level fields replaced (e.g. ``duration_s``)."""
    data = scn.model_dump()
    data.update(updates)
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        problems = validation_problems(e)
        raise ConfigError(f"scenario {scn.name}: {len(problems)} problem(s)", problems) from e


__all__ = [
    "ENDOVIS_ENV",
    "ENDOVIS_PACKAGED",
    "BodyWall",
    "CableElasticity",
    "CsvInstrument",
    "DHPerturbation",
    "Disturbances",
    "Dropouts",
    "EndoVisInstrument",
    "Friction",
    "ImageNoise",
    "Instrument",
    "Jitter",
    "KinematicsSpec",
    "Latency",
    "Payload",
    "ProcessNoise",
    "Scenario",
    "ScriptedInstrument",
    "SensorSpec",
    "TargetSpec",
    "TrackedSpec",
    "TrocarSpec",
    "Waypoint",
    "available_scenarios",
    "find_scenario",
    "load_scenario",
    "load_scenario_config",
    "scenario_dirs",
    "scenario_with",
]
