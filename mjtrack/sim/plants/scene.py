"""Composing the MuJoCo scene: arena + N UAVs + target, from a scenario.

One function, :func:`build_scene`, writes ``models/arena.xml`` with N copies
of ``models/uav.xml``'s airframe (name prefix ``uav{i}/``) and one of
``models/target.xml``'s vehicle (``target/``) as one MJCF document
(:func:`compose_mjcf`), with the actuator gains and ranges set from the
scenario; parses and compiles it once with an ``init`` keyframe holding the
initial state; and resolves every name the code touches to index arrays once.
Every MJCF name used in code is spelt here, once.

Why one document: ``MjSpec.attach`` per UAV costs more the larger the spec
(0.16 / 0.70 / 3.9 / 35 s at N = 64 / 256 / 512 / 1024), and so does adding
bodies to one spec directly (MuJoCo 4.0 re-lists and re-hashes the whole tree
on every element added) and MJCF ``replicate`` (an attach per copy: 2.6 s at
1024). One generated document, parsed once, took 0.56 s at N = 1024.
In MuJoCo 4.0 even so the parser's cost per element grew with the document
(each element added re-serialised and re-hashed the whole spec: a document
twice as long took 4-5x as long to parse; since MuJoCo 4.1 appending an
element is O(1), and 4.2's parse of 4096 UAVs took 0.30 against 1.97 s).
Compiling is still faster than linear in both: ``mj_setConst`` works
through every body's dense Jacobian over all nv DOFs (0.64 s of a 1024-UAV
compile, 3.1 s of a 4096-UAV one, measured alone). So the plant's model
leaves out what only drawing needs
(``build_scene(..., visuals=False)``); the full model, what renderers and
``model.xml`` get, is composed as text on demand (:meth:`Scene.to_xml`) and
parsed only by whoever draws it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from ...resources import models_dir
from ...style import uav_colours

__all__ = ["build_scene", "compose_mjcf", "resolve_index", "Scene", "SceneIndex", "UAV_PREFIX", "TARGET_PREFIX"]

# MJCF names (see models/*.xml).
UAV_PREFIX = "uav{i}/"
TARGET_PREFIX = "target/"
UAV_BODY, TARGET_BODY = "airframe", "chassis"
JOINT_X, JOINT_Y, JOINT_YAW = "x", "y", "yaw"
UAV_ACT_X, UAV_ACT_Y, UAV_ACT_YAW = "vel_x", "vel_y", "yaw_rate"
TARGET_ACT_X, TARGET_ACT_Y, TARGET_ACT_YAW = "acc_x", "acc_y", "yaw_rate"
UAV_MARKERS = ("marker_body", "marker_wing")
KEYFRAME = "init"
CAMERAS = ("overview", "topdown", "target/follow")

# The airframe's inertia in uav.xml belongs to this mass; it scales with it.
_UAV_REFERENCE_MASS_KG = 18.0
_TARGET_REFERENCE_MASS_KG = 1500.0
#: Standard gravity, m/s^2 (the bank-to-turn airframe's coordinated turn w = g tan(phi) / V).
G = 9.80665


@dataclass(frozen=True)
class SceneIndex:
    """Index arrays into MjModel/MjData, resolved once from names.

    uav_qpos: (N, 3) qpos addresses of slide x, slide y, hinge yaw.
    uav_dof: (N, 3) dof (qvel) addresses of the same joints.
    uav_ctrl: (N, 3) actuator ids of vel_x, vel_y, yaw_rate.
    uav_act: (N, 2) act addresses of vel_x, vel_y (their velocity set-points).
    uav_body: (N,) body ids; uav_origin: (N, 2) the bodies' world x, y at qpos = 0.
    target_*: the same for the target (shapes (3,), (2,), () and (2,)).
    """

    uav_qpos: np.ndarray
    uav_dof: np.ndarray
    uav_ctrl: np.ndarray
    uav_act: np.ndarray
    uav_body: np.ndarray
    uav_origin: np.ndarray
    target_qpos: np.ndarray
    target_dof: np.ndarray
    target_ctrl: np.ndarray
    target_act: np.ndarray
    target_body: int
    target_origin: np.ndarray


@dataclass
class Scene:
    """A compiled scene: ``model`` (with or without its visuals, see
    :func:`build_scene`), its ``index``, and what it was composed from."""

    scenario: Any
    keyframe: dict[str, np.ndarray]
    model: mujoco.MjModel
    index: SceneIndex

    def to_xml(self) -> str:
        """The full composed model as MJCF (visuals and the ``init`` keyframe included)."""
        return compose_mjcf(self.scenario, keyframe=self.keyframe)


def resolve_index(model: mujoco.MjModel, n: int) -> SceneIndex:
    """Resolve the names of a composed model with n UAVs to index arrays."""

    def jq(name):
        return model.jnt_qposadr[model.joint(name).id]

    def jd(name):
        return model.jnt_dofadr[model.joint(name).id]

    def act(name):
        return model.actuator(name).id

    pre = [UAV_PREFIX.format(i=i) for i in range(n)]
    joints = (JOINT_X, JOINT_Y, JOINT_YAW)
    uav_qpos = np.array([[jq(p + j) for j in joints] for p in pre], dtype=np.intp).reshape(n, 3)
    uav_dof = np.array([[jd(p + j) for j in joints] for p in pre], dtype=np.intp).reshape(n, 3)
    uav_ctrl = np.array(
        [[act(p + a) for a in (UAV_ACT_X, UAV_ACT_Y, UAV_ACT_YAW)] for p in pre], dtype=np.intp
    ).reshape(n, 3)
    uav_act = model.actuator_actadr[uav_ctrl[:, :2]]
    uav_body = np.array([model.body(p + UAV_BODY).id for p in pre], dtype=np.intp)
    t = TARGET_PREFIX
    target_ctrl = np.array([act(t + a) for a in (TARGET_ACT_X, TARGET_ACT_Y, TARGET_ACT_YAW)], dtype=np.intp)
    target_body = model.body(t + TARGET_BODY).id
    return SceneIndex(
        uav_qpos=uav_qpos,
        uav_dof=uav_dof,
        uav_ctrl=uav_ctrl,
        uav_act=uav_act,
        uav_body=uav_body,
        uav_origin=model.body_pos[uav_body, :2].copy(),
        target_qpos=np.array([jq(t + j) for j in joints], dtype=np.intp),
        target_dof=np.array([jd(t + j) for j in joints], dtype=np.intp),
        target_ctrl=target_ctrl,
        target_act=model.actuator_actadr[target_ctrl[:2]],
        target_body=int(target_body),
        target_origin=model.body_pos[target_body, :2].copy(),
    )


def _el(root: ET.Element, tag: str, name: str) -> ET.Element:
    """The ``tag`` element called ``name`` in a model file's tree."""
    el = root.find(f".//{tag}[@name='{name}']")
    if el is None:
        raise ValueError(f"the model has no <{tag} name={name!r}>")
    return el


def _section(root: ET.Element, tag: str) -> ET.Element:
    """``root``'s child ``tag``, added if the file has none."""
    el = root.find(tag)
    return el if el is not None else ET.SubElement(root, tag)


def _scale_inertial(body: ET.Element, m: float, reference_kg: float) -> np.ndarray:
    """Set the body's <inertial> mass to m, its inertia scaled by m / reference_kg
    (the file's inertia belongs to its reference mass); returns the inertia."""
    inertial = body.find("inertial")
    if inertial is None or "diaginertia" not in inertial.attrib:
        raise ValueError(f"body {body.get('name')!r} needs an <inertial> with a diaginertia")
    inertia: np.ndarray = np.array(inertial.attrib["diaginertia"].split(), float) * (m / reference_kg)
    inertial.set("mass", _nums(m))
    inertial.set("diaginertia", _nums(*inertia))
    return inertia


def _nums(*x: float) -> str:
    """MJCF numbers at full double precision (the parsed doubles are the ones given)."""
    return " ".join(repr(float(v)) for v in x)


def largest_command_mps2(scenario) -> float:
    """The largest planar acceleration Eq. (11) can ask for under the scenario's
    limits, m/s^2: hypot(|a|_max, v_max |w|_max). The autopilot's control range
    is mujoco.thrust_margin times it."""
    ctl = scenario.control
    (a_lo, a_hi), (w_lo, w_hi) = ctl.accel_limits_mps2, ctl.turn_rate_limits_rps
    return math.hypot(max(abs(a_lo), abs(a_hi)), ctl.speed_limits_mps[1] * max(abs(w_lo), abs(w_hi)))


def _configure_uav(root: ET.Element, scenario) -> None:
    """Set models/uav.xml's mass, inertia, drag, gains and ranges (the tree of
    the file, in place) from the scenario's [mujoco] and [control] sections."""
    mj, ctl = scenario.mujoco, scenario.control
    m, c = mj.uav_mass_kg, mj.drag_coefficient_nspm
    w_lo, w_hi = ctl.turn_rate_limits_rps
    v_max = ctl.speed_limits_mps[1]
    u_max = largest_command_mps2(scenario)
    body = _el(root, "body", UAV_BODY)
    body.set("pos", _nums(0.0, 0.0, mj.altitude_m))
    inertia = _scale_inertial(body, m, _UAV_REFERENCE_MASS_KG)
    for j in (JOINT_X, JOINT_Y):
        _el(root, "joint", j).set("damping", _nums(c))  # linear aerodynamic drag, N s/m
    kv = m / mj.speed_servo_tau_s
    # The force for the largest command on the heaviest airframe, and for the drag at the largest ground
    # speed: MuJoCo's damping acts on the ground velocity, so a tailwind (and its gusts, to 3 sigma) adds
    # to it (without, drag 60 N s/m in a 20 m/s tailwind held 29 m/s of a 30 m/s set-point, silently).
    wind = scenario.wind
    gusts = 3.0 * wind.turbulence_intensity_mps if wind.turbulence != "none" else 0.0
    heavy = 1.0 + mj.mass_spread
    f_max = mj.thrust_margin * m * heavy * u_max + c * heavy * (v_max + wind.speed_mps + gusts)
    for name in (UAV_ACT_X, UAV_ACT_Y):
        a = _el(root, "general", name)
        a.set("gainprm", _nums(kv + c))  # feed-forward of drag at the set-point
        a.set("biasprm", _nums(0.0, 0.0, -kv))
        a.set("ctrlrange", _nums(-mj.thrust_margin * u_max, mj.thrust_margin * u_max))
        a.set("forcerange", _nums(-f_max, f_max))
    kv_yaw = float(inertia[2]) / mj.yaw_servo_tau_s
    yaw = _el(root, "velocity", UAV_ACT_YAW)
    yaw.set("kv", _nums(kv_yaw))
    if mj.airframe == "bank_to_turn":
        # The yaw servo follows the coordinated turn's rate g tan(phi) / V, which the
        # bank limit bounds by g tan(phi_max) / v_min (the controller keeps |w| <= w_max;
        # the servo's range only has to let the airframe's turn through).
        w_ct = G * math.tan(mj.bank_limit_rad) / ctl.speed_limits_mps[0]
        w_lo, w_hi = min(w_lo, -w_ct), max(w_hi, w_ct)
    yaw.set("ctrlrange", _nums(w_lo, w_hi))
    tq = mj.thrust_margin * kv_yaw * (w_hi - w_lo)
    yaw.set("forcelimited", "true")
    yaw.set("forcerange", _nums(-tq, tq))


def _configure_target(root: ET.Element, scenario) -> None:
    """Set models/target.xml's mass, inertia and servo gains (in place) from the scenario."""
    mj = scenario.mujoco
    m = mj.target_mass_kg
    inertia = _scale_inertial(_el(root, "body", TARGET_BODY), m, _TARGET_REFERENCE_MASS_KG)
    kv = m / mj.target_servo_tau_s
    for name in (TARGET_ACT_X, TARGET_ACT_Y):
        a = _el(root, "general", name)
        a.set("gainprm", _nums(kv))
        a.set("biasprm", _nums(0.0, 0.0, -kv))
    _el(root, "velocity", TARGET_ACT_YAW).set("kv", _nums(float(inertia[2]) / mj.target_servo_tau_s))


#: The scenario's integrator names (``mujoco.integrator``) as MJCF spells them (its keywords are case-sensitive).
_INTEGRATORS = {"implicitfast": "implicitfast", "implicit": "implicit", "euler": "Euler", "rk4": "RK4"}


def build_scene(scenario, visuals: bool = True) -> Scene:
    """Compose, configure and compile the scene for ``scenario``.

    The whole team is written as one MJCF document (:func:`compose_mjcf`)
    and parsed and compiled once (one ``MjSpec.attach`` per UAV cost more the
    larger the spec: 35 s at N = 1024). The ``init`` keyframe holds the
    initial state: UAVs at their positions, headings and speed (velocity
    set-points equal to the velocity), the target at its initial position
    and velocity.

    ``visuals=False`` compiles a model for simulation only: the vehicles
    without their geoms and sites (all massless drawing parts that collide
    with nothing: the bodies' inertia is explicit) and the arena's builtin
    textures at 8 x 8 pixels (generated pixel by pixel, they were 17 of the
    18 ms an N = 4 scene took to compile). The dynamics are the same to the
    bit; MuJoCo's parser costs more per element the more elements a document
    has, so leaving out 7 of a UAV's 14 elements cut the scene of 4096 UAVs
    from 12 to 3.5 s, and a physics step of 1024 UAVs by a fifth (no geom
    poses to compute). :meth:`Scene.to_xml`, what renderers and
    ``model.xml`` get, is the full model either way.
    """
    n = scenario.uav_positions().shape[0]
    # The keyframe's vectors are laid out for the composed tree (each vehicle's
    # x, y, yaw joints and its two velocity-servo activations, UAVs first, then
    # the target), so the scene compiles once; the layout is checked against the
    # compiled model's own addresses, and the keyframe written again from them
    # if the models ever change shape.
    layout = _predicted_index(n)
    key = _initial_state(scenario, layout, 3 * (n + 1), 2 * (n + 1))
    model = _compile(compose_mjcf(scenario, keyframe=key, visuals=visuals), visuals)
    idx = resolve_index(model, n)
    if not _same_layout(idx, layout) or model.nq != 3 * (n + 1) or model.na != 2 * (n + 1):
        key = _initial_state(scenario, idx, model.nq, model.na, model.qpos0)
        model = _compile(compose_mjcf(scenario, keyframe=key, visuals=visuals), visuals)
    return Scene(scenario, key, model, idx)


def _compile(xml: str, textures: bool) -> mujoco.MjModel:
    """The model of the MJCF ``xml``; without ``textures``, its textures at 8 x 8 pixels."""
    spec = mujoco.MjSpec.from_string(xml)
    if not textures:
        for t in spec.textures:
            t.width = t.height = 8
    return spec.compile()


#: Attributes of models/uav.xml and models/target.xml elements that hold an
#: element's name or refer to one by name (prefixed with the vehicle's prefix).
_NAME_ATTRS = ("name", "joint", "site", "body", "tendon", "target", "objname")
#: The sections a vehicle's MJCF file may have (others would need merging rules).
_VEHICLE_SECTIONS = {"compiler", "default", "worldbody", "actuator"}


def _vehicle_parts(
    root: ET.Element, what: str, compiler: dict
) -> tuple[list[ET.Element], ET.Element, list[ET.Element]]:
    """A vehicle file's default classes, its one body and its actuators."""
    extra = {el.tag for el in root} - _VEHICLE_SECTIONS
    if extra:
        raise ValueError(f"{what}: sections {sorted(extra)} are not supported by the scene composer")
    comp = root.find("compiler")
    if (comp.attrib if comp is not None else {}) != compiler:
        raise ValueError(f"{what}: its <compiler> settings must equal the arena's ({compiler})")
    dflt = root.find("default")
    classes = list(dflt) if dflt is not None else []
    if any(c.tag != "default" for c in classes) or (dflt is not None and dflt.attrib):
        raise ValueError(f"{what}: top-level defaults outside a named class are not supported by the scene composer")
    bodies = root.findall("worldbody/*")
    if len(bodies) != 1 or bodies[0].tag != "body":
        raise ValueError(f"{what}: the worldbody must hold exactly one body")
    act = root.find("actuator")
    return classes, bodies[0], list(act) if act is not None else []


def _prefixed(el: ET.Element, prefix: str, classes: bool) -> ET.Element:
    """``el`` (modified in place) with its names and name references
    prefixed, and its class references too if ``classes``."""
    for e in el.iter():
        for a in _NAME_ATTRS:
            v = e.get(a)
            if v is not None:
                e.set(a, prefix + v)
        if classes:
            for a in ("class", "childclass"):
                v = e.get(a)
                if v is not None:
                    e.set(a, prefix + v)
    return el


def compose_mjcf(scenario, keyframe: dict[str, np.ndarray] | None = None, visuals: bool = True) -> str:
    """The scene of ``scenario`` as one MJCF document, with the ``init``
    ``keyframe`` if given ({"qpos": (nq,), "qvel": (nv,), "act": (na,)}) and
    without the vehicles' geoms and sites unless ``visuals``.

    ``models/arena.xml`` with N copies of ``models/uav.xml``'s body and
    actuators (names prefixed ``uav{i}/``, each body in a frame at its initial
    position, its marker geoms in its colour), then ``models/target.xml``'s
    (prefixed ``target/``, its default classes too), configured from the
    scenario. The files' own text is kept and the scenario's numbers are
    written at full precision, so the model is the one the files and the
    scenario describe, to the last bit. The UAVs share one set of default
    classes (uav.xml's, under their own names).
    """
    d = models_dir()
    root = ET.parse(d / "arena.xml").getroot()
    uav = ET.parse(d / "uav.xml").getroot()
    target = ET.parse(d / "target.xml").getroot()
    _configure_uav(uav, scenario)
    _configure_target(target, scenario)
    comp = root.find("compiler")
    compiler = dict(comp.attrib) if comp is not None else {}
    u_classes, u_body, u_acts = _vehicle_parts(uav, "models/uav.xml", compiler)
    t_classes, t_body, t_acts = _vehicle_parts(target, "models/target.xml", compiler)
    if not visuals:
        for vehicle in (u_body, t_body):
            for parent in list(vehicle.iter()):
                for child in [c for c in parent if c.tag in ("geom", "site")]:
                    parent.remove(child)

    if scenario.mujoco.integrator not in _INTEGRATORS:
        raise ValueError(f"unknown integrator {scenario.mujoco.integrator!r}; choose one of {', '.join(_INTEGRATORS)}")
    option = _section(root, "option")
    option.set("timestep", _nums(scenario.timing.physics_timestep_s))
    option.set("integrator", _INTEGRATORS[scenario.mujoco.integrator])
    q0 = scenario.uav_positions()
    n = q0.shape[0]
    t0 = np.asarray(scenario.target.initial_position_m, float)
    everyone = np.vstack([q0, t0[None]])
    centre = everyone.mean(axis=0)
    stat = _section(root, "statistic")
    stat.set("center", _nums(centre[0], centre[1], 0.0))
    stat.set("extent", _nums(float(np.ptp(everyone, axis=0).max()) + 500.0))
    # MuJoCo's arena (mjData's stack; no contacts here): its default grows with nv^2 (550 MB of address space
    # at N = 1024, 15 GB at 6144) and failed to allocate from 8192 UAVs on ("Could not allocate memory"). A
    # step, and the compiler's mj_setConst, use about 320 bytes a UAV: 16 MiB and 4 KiB a vehicle is ten times that.
    _section(root, "size").set("memory", str((16 << 20) + (4 << 10) * (n + 1)))
    _cover(root, everyone)

    world = _section(root, "worldbody")
    dflt = root.find("default")
    if dflt is None:
        dflt = ET.Element("default")
        root.insert(list(root).index(world), dflt)
    dflt.extend(u_classes)
    dflt.extend(_prefixed(c, TARGET_PREFIX, classes=True) for c in t_classes)
    world.append(ET.Element("TEAM_BODIES"))  # placeholders, filled in as text below
    target_frame = ET.SubElement(world, "frame", pos=_nums(t0[0], t0[1], 0.0))
    target_frame.append(_prefixed(t_body, TARGET_PREFIX, classes=True))
    act = _section(root, "actuator")
    act.append(ET.Element("TEAM_ACTUATORS"))
    act.extend(_prefixed(a, TARGET_PREFIX, classes=True) for a in t_acts)

    # One UAV's body and actuators as text with placeholders for its prefix and
    # colour; each UAV is that text filled in (no element tree per UAV).
    _prefixed(u_body, "@PREFIX@", classes=False)
    for g in u_body.iter("geom"):
        if g.get("name") in {"@PREFIX@" + m for m in UAV_MARKERS}:
            g.set("rgba", "@RGBA@")
    body_xml = ET.tostring(u_body, encoding="unicode")
    acts_xml = "".join(ET.tostring(_prefixed(a, "@PREFIX@", classes=False), encoding="unicode") for a in u_acts)
    bodies, actuators = [], []
    for i, rgba in enumerate(uav_colours(n)):
        prefix = UAV_PREFIX.format(i=i)
        body = body_xml.replace("@PREFIX@", prefix).replace("@RGBA@", _nums(*rgba))
        bodies.append(f'<frame pos="{_nums(q0[i, 0], q0[i, 1], 0.0)}">{body}</frame>')
        actuators.append(acts_xml.replace("@PREFIX@", prefix))
    if keyframe is not None:
        frames = _section(root, "keyframe")
        ET.SubElement(
            frames, "key", {"name": KEYFRAME, **{k: _nums(*np.asarray(v, float)) for k, v in keyframe.items()}}
        )
    xml = ET.tostring(root, encoding="unicode")
    return xml.replace("<TEAM_BODIES />", "".join(bodies)).replace("<TEAM_ACTUATORS />", "".join(actuators))


#: The ground is widened where the team or the target starts closer than this to its edge, m; it then
#: reaches GROUND_MARGIN_M beyond them (they fly on from there).
GROUND_EDGE_M, GROUND_MARGIN_M = 1000.0, 3000.0


def _cover(root: ET.Element, points: np.ndarray) -> None:
    """Widen the arena's ground plane (and its 100 m grid squares with it) where
    ``points`` (P, 2) m start within GROUND_EDGE_M of its edge or beyond: a team
    of thousands flew off the 10 km plane into the sky. The plane then covers
    the file's and reaches GROUND_MARGIN_M beyond the points; otherwise it is
    left as the file has it."""
    ground = root.find("worldbody/geom[@name='ground']")
    if ground is None:
        return
    size = [float(v) for v in ground.get("size", "5000 5000 1").split()]
    pos = np.array([float(v) for v in ground.get("pos", "0 0 0").split()[:2]])
    old_lo, old_hi = pos - size[:2], pos + size[:2]
    lo, hi = points.min(axis=0), points.max(axis=0)
    if (lo - GROUND_EDGE_M >= old_lo).all() and (hi + GROUND_EDGE_M <= old_hi).all():
        return
    lo, hi = np.minimum(old_lo, lo - GROUND_MARGIN_M), np.maximum(old_hi, hi + GROUND_MARGIN_M)
    c, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
    ground.set("pos", _nums(c[0], c[1], 0.0))
    ground.set("size", _nums(half, half, *size[2:]))
    material = root.find(f"asset/material[@name='{ground.get('material')}']")
    if material is not None and "texrepeat" in material.attrib:  # (the file's squares, per metre of plane)
        rx, ry = (float(v) for v in material.get("texrepeat", "1 1").split())
        material.set("texrepeat", _nums(rx * half / size[0], ry * half / size[1]))


def _predicted_index(n: int) -> SceneIndex:
    """The addresses a scene of n UAVs composed by :func:`build_scene` has:
    one x, y, yaw block (qpos, dof) and one pair of activations per vehicle."""
    k = np.arange(n)[:, None]
    three, two = 3 * k + np.arange(3), 2 * k + np.arange(2)
    t3, t2 = 3 * n + np.arange(3), 2 * n + np.arange(2)
    z = np.zeros((n, 2))
    return SceneIndex(
        uav_qpos=three,
        uav_dof=three,
        uav_ctrl=three,
        uav_act=two,
        uav_body=k[:, 0],
        uav_origin=z,
        target_qpos=t3,
        target_dof=t3,
        target_ctrl=t3,
        target_act=t2,
        target_body=n + 1,
        target_origin=np.zeros(2),
    )


def _same_layout(a: SceneIndex, b: SceneIndex) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f))
        for f in ("uav_qpos", "uav_dof", "uav_act", "target_qpos", "target_dof", "target_act")
    )


def _initial_state(scenario, idx: SceneIndex, nq: int, na: int, qpos0: np.ndarray | None = None) -> dict:
    """qpos, qvel, act of the initial state: UAVs at their headings and speed
    (velocity set-points equal to the velocity), the target at its velocity."""
    qpos = np.zeros(nq) if qpos0 is None else qpos0.copy()
    qvel, act = np.zeros(nq), np.zeros(na)  # (slide and hinge joints: nv = nq)
    th0 = scenario.uav_headings()
    v0 = scenario.uavs.initial_speed_mps * np.stack([np.cos(th0), np.sin(th0)], axis=1)
    qpos[idx.uav_qpos[:, 2]] = th0
    qvel[idx.uav_dof[:, :2]] = v0
    act[idx.uav_act] = v0
    pt = np.asarray(scenario.target.initial_velocity_mps, float)
    qpos[idx.target_qpos[2]] = math.atan2(pt[1], pt[0]) if np.any(pt) else 0.0
    qvel[idx.target_dof[:2]] = pt
    act[idx.target_act] = pt
    return {"qpos": qpos, "qvel": qvel, "act": act}
