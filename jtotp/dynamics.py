"""Rigid-body dynamics along the path: tau = m sddot + c sdot^2 + g, with coefficients from MJX, vmapped.

m = M(q) q', c = M(q) q'' + C(q, q') q', g = gravity torque, M with the joints' armature. They come from MJX's
smooth pipeline (kinematics, com_pos, com_vel, three rne passes per node: `Robot._node`) on a dynamics-only copy
of the model (no contacts, no passive forces, no constraint forces), so they equal MuJoCo C's mj_inverse without
passive forces. The solver's rows and the gradient's Lagrangian take them from that one definition.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib.resources
import io
import os
import threading
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np

from . import _cache, _xla
from .limits import Limits


_MJX, _MJX_LOCK = [], threading.Lock()


def _mjx():
    # MJX prints "Failed to import warp" on stdout at import time; keep stdout clean for command-line use. Once,
    # under a lock: redirections that overlap on two threads restore each other's stand-ins, and stdout is lost.
    if not _MJX:
        with _MJX_LOCK:
            if not _MJX:
                with contextlib.redirect_stdout(io.StringIO()):
                    from mujoco import mjx
                _MJX.append(mjx)
    return _MJX[0]


class RobotModelError(ValueError):
    """A model file that cannot be used for retiming (unreadable, no joints, unsupported joints, ...)."""


def _load(path: str):
    import mujoco

    if not os.path.isfile(path):
        raise RobotModelError(f"robot model file not found: {path!r}")
    try:
        if path.lower().endswith(".urdf"):
            root = ET.parse(path).getroot()
            if root.tag != "robot":
                raise RobotModelError(f"{path!r} is not a URDF robot (root element <{root.tag}>)")
            for link in root.iter("link"):
                for tag in ("visual", "collision"):
                    for e in link.findall(tag):
                        link.remove(e)  # meshes are not needed for dynamics and may not be resolvable
            ext = ET.SubElement(root, "mujoco")
            ET.SubElement(ext, "compiler", discardvisual="true", strippath="true")
            return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
        return mujoco.MjModel.from_xml_path(path)
    except RobotModelError:
        raise
    except Exception as e:  # mujoco raises ValueError with the parser's message; ET raises ParseError
        raise RobotModelError(f"cannot load robot model {path!r}: {e}") from e


def _dynamics_only(m):
    """A copy of the model that MJX accepts and that has no contact, constraint or passive terms."""
    import mujoco

    m = m.__copy__()
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    m.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
                              | mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER)
    m.geom_contype[:] = 0
    m.geom_conaffinity[:] = 0
    return m


def _torque_limits(m, jnt_ids):
    """Per retimed joint: (lower, upper, source) from the model (joint actuatorfrcrange, actuator forcerange, or a
    motor's ctrlrange times gear); (-inf, inf, 'none') where the model defines none."""
    import mujoco

    lo, hi, src = [], [], []
    for j in jnt_ids:
        if m.jnt_actfrclimited[j]:
            lo.append(m.jnt_actfrcrange[j, 0]); hi.append(m.jnt_actfrcrange[j, 1]); src.append("joint actuatorfrcrange")
            continue
        acts = [a for a in range(m.nu)
                if int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT) and m.actuator_trnid[a, 0] == j]
        lim = None
        for a in acts:
            gear = m.actuator_gear[a, 0]
            if m.actuator_forcelimited[a]:
                lim = (m.actuator_forcerange[a] * abs(gear), "actuator forcerange")
            elif (m.actuator_ctrllimited[a] and int(m.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)
                  and int(m.actuator_dyntype[a]) == int(mujoco.mjtDyn.mjDYN_NONE)):
                lim = (np.sort(m.actuator_ctrlrange[a] * m.actuator_gainprm[a, 0] * gear), "motor ctrlrange x gear")
        if lim is None:
            lo.append(-np.inf); hi.append(np.inf); src.append("none")
        else:
            lo.append(lim[0][0]); hi.append(lim[0][1]); src.append(lim[1])
    return np.array(lo), np.array(hi), tuple(src)


_COMPILED: dict = {}  # (Robot.key, name) -> a jitted MJX function, shared by the robots of one model


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """A robot for retiming: which joints are retimed, its dynamics (MuJoCo) and its limits.

    mj_model: the dynamics-only `mujoco.MjModel` used (no contacts, constraints or passive forces);
    joint_names: the retimed joints, in the order of the path's columns; limits: what the model file or the bundled
    data sheet defines (`Limits`); torque_source: where each joint's torque limit came from;
    position_lower/upper: joint ranges (+-inf where unlimited); tool_site: the model's site whose speed and
    acceleration `Limits.tool_speed` and `tool_acceleration` bound (None: no tool point).
    damping, frictionloss (dof,): each retimed joint's viscous damping b and Coulomb friction f_c (the model's
    dof_damping, dof_frictionloss, unless `from_file(friction=False)`; `with_friction` overrides them), which the
    motor overcomes: its torque is the rigid-body one plus b qd + f_c sign(qd).
    """

    mj_model: object
    joint_names: tuple
    qpos_index: np.ndarray
    dof_index: np.ndarray
    qpos_template: np.ndarray
    limits: Limits
    torque_source: tuple
    position_lower: np.ndarray
    position_upper: np.ndarray
    tool_site: str | None = None
    damping: np.ndarray | None = None  # (dof,); None: zeros
    frictionloss: np.ndarray | None = None

    def __post_init__(self):
        for name in ("damping", "frictionloss"):
            object.__setattr__(self, name, _friction_values(getattr(self, name), self.dof, name))

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def friction(self):
        """(damping, frictionloss), each (dof,), or None where both are zero (the rigid-body torque alone)."""
        if not (np.any(self.damping) or np.any(self.frictionloss)):
            return None
        return self.damping, self.frictionloss

    def with_friction(self, damping=None, frictionloss=None) -> "Robot":
        """This robot with other joint friction: damping b and frictionloss f_c, each a scalar or (dof,), >= 0
        (None: as it is; 0: none). The dynamics model and its compiled functions are shared."""
        return dataclasses.replace(self, damping=self.damping if damping is None else damping,
                                   frictionloss=self.frictionloss if frictionloss is None else frictionloss)

    def __getstate__(self):
        # pickled (to Ray workers, other processes) as its fields, the MjModel as MJB bytes (MuJoCo's own pickling),
        # never the JAX arrays and compiled functions cached on it: the receiver builds its own
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def default(cls) -> "Robot":
        """The bundled Franka Panda (7 DOF) with its data-sheet limits (jtotp/data/panda.xml); its tool site is
        the flange ("flange", link 8's origin, 0.107 m beyond joint 7 on its axis)."""
        return cls.from_file(str(importlib.resources.files("jtotp").joinpath("data/panda.xml")), tool_site="flange")

    @classmethod
    def from_file(cls, path, joints=None, locked=None, tool_site=None, friction: bool = True) -> "Robot":
        """Loads an MJCF or URDF file (hinge and slide joints).

        `joints`: names of the retimed joints (default: every hinge/slide joint); the others are locked at
        `locked` (a dict name -> position, default 0). Torque limits come from the model where it defines them.
        `tool_site`: the name of a site of the model, the tool point of `Limits.tool_speed`/`tool_acceleration`.
        `friction`: take the joints' damping and frictionloss from the model (MJCF joint `damping`,
        `frictionloss`) into the torque (True), or leave them out (False; `with_friction` sets other values).
        """
        import mujoco

        path = os.fspath(path)
        m = _dynamics_only(_load(path))
        names = [m.joint(i).name for i in range(m.njnt)]
        unsupported = (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL))
        bad = [n for i, n in enumerate(names) if int(m.jnt_type[i]) in unsupported]
        if joints is None:
            if bad:
                raise RobotModelError(f"{path!r} has free/ball joints {bad}, which cannot be retimed; pass `joints=` "
                                      "to pick hinge/slide joints (the others are locked)")
            joints = names
        joints = list(joints)
        if not joints:
            raise RobotModelError(f"{path!r} has no joints to retime")
        for n in joints:
            if n not in names:
                raise RobotModelError(f"joint {n!r} is not in {path!r}; its joints are {names}")
            if n in bad:
                raise RobotModelError(f"joint {n!r} is a free/ball joint, which cannot be retimed")
        jid = [names.index(n) for n in joints]
        template = m.qpos0.copy()
        locked = dict(locked or {})
        for n in names:
            i = names.index(n)
            if n not in joints and n not in bad:
                template[m.jnt_qposadr[i]] = float(locked.pop(n, 0.0))
        if locked:
            raise RobotModelError(f"locked: {sorted(locked)} are not lockable joints of {path!r}")
        if tool_site is not None and mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, str(tool_site)) < 0:
            sites = [m.site(i).name for i in range(m.nsite)]
            raise RobotModelError(f"tool_site {tool_site!r} is not a site of {path!r}; its sites are {sites}")
        lo, hi, src = _torque_limits(m, jid)
        limits = _sheet_limits(m, len(jid))
        torque = None if np.all(np.isinf(lo)) else (lo, hi)  # a joint without a limit stays unconstrained (inf)
        if limits.torque is None:
            limits = limits.replace(torque=torque)
        rng = m.jnt_range[jid]
        limited = m.jnt_limited[jid].astype(bool)
        dofs = m.jnt_dofadr[jid]
        return cls(mj_model=m, joint_names=tuple(joints), qpos_index=m.jnt_qposadr[jid].copy(),
                   dof_index=dofs.copy(), qpos_template=template, limits=limits, torque_source=src,
                   position_lower=np.where(limited, rng[:, 0], -np.inf), position_upper=np.where(limited, rng[:, 1], np.inf),
                   tool_site=None if tool_site is None else str(tool_site),
                   damping=m.dof_damping[dofs] if friction else None,
                   frictionloss=m.dof_frictionloss[dofs] if friction else None)

    @functools.cached_property
    def _mjx_model(self):
        # concrete arrays even when first needed inside a jit trace (they are cached on the robot)
        with jax.enable_x64(True), jax.ensure_compile_time_eval():
            return _mjx().put_model(self.mj_model)

    @functools.cached_property
    def _constants(self):
        with jax.enable_x64(True), jax.ensure_compile_time_eval():  # concrete, even if first needed under jit
            return jnp.asarray(self.qpos_index), jnp.asarray(self.dof_index), jnp.asarray(self.qpos_template)

    @functools.cached_property
    def key(self) -> str:
        """A fingerprint of the dynamics model (its MJB bytes) and of the retimed joints: robots with equal keys
        share their compiled MJX functions (a robot loaded again compiles nothing again)."""
        import hashlib

        import mujoco

        mjb = np.empty(mujoco.mj_sizeModel(self.mj_model), np.uint8)
        mujoco.mj_saveModel(self.mj_model, None, mjb)
        h = hashlib.sha256(mjb.tobytes())
        for a in (self.qpos_index, self.dof_index, self.qpos_template):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        return h.hexdigest()

    def _shared(self, name, build):
        """The jitted function `name` of this robot's model, built once per key (see `key`)."""
        key = (self.key, name)
        if key not in _COMPILED:
            _COMPILED[key] = build()
        return _COMPILED[key]

    @functools.cached_property
    def _coefficients(self):
        return self._shared("coefficients", lambda: _cache.Program(jax.vmap(self._node), f"mjx-coefficients-"
                                                                   f"{self.key[:16]}", compiler_options=_xla.MJX))

    def _node(self, q, dq, ddq):
        """(m, c, g) (dof,) at one node of a path, from the states (dof,) q, q', q'': the one definition behind the
        solver's rows (`coefficients`, compiled) and the gradient's (`inverse_coefficients`, traced into it).
        Three inverse-dynamics (RNE) passes over one kinematics pass: tau(q, 0, 0) = g, tau(q, 0, q') = m + g,
        tau(q, q', q'') = c + g, as MuJoCo's mj_inverse without passive forces (friction is a family of its own).
        RNE's inertia term leaves the joints' rotor inertia (MJCF `armature`) out, which the mass matrix holds:
        it is added here. At qvel = 0 the velocity terms that `com_vel` computes, cvel and cdof_dot, are zero:
        they are set so, not computed (about a fifth to a third of the node's time, ad hoc)."""
        mjx, mx = _mjx(), self._mjx_model
        qadr, vadr, template = self._constants
        nv = self.mj_model.nv
        armature = np.asarray(self.mj_model.dof_armature)[self.dof_index]
        full = lambda values: jnp.zeros(nv, values.dtype).at[vadr].set(values)
        d = mjx.make_data(mx).replace(qpos=template.at[qadr].set(q))
        d = mjx.com_pos(mx, mjx.kinematics(mx, d))
        still = d.replace(cvel=jnp.zeros_like(d.cvel), cdof_dot=jnp.zeros_like(d.cdof_dot))  # qvel = 0
        g = mjx.rne(mx, still).qfrc_bias[vadr]
        mg = mjx.rne(mx, still.replace(qacc=full(dq)), flg_acc=True).qfrc_bias[vadr] + armature * dq
        moving = mjx.com_vel(mx, d.replace(qvel=full(dq)))
        cg = mjx.rne(mx, moving.replace(qacc=full(ddq)), flg_acc=True).qfrc_bias[vadr] + armature * ddq
        return mg - g, cg - g, g

    @functools.cached_property
    def _tool(self):
        return self._shared(f"tool-{self.tool_site}", lambda: _cache.Program(
            jax.vmap(self._tool_node), f"mjx-tool-{self.key[:16]}-{self.tool_site}", compiler_options=_xla.MJX))

    @functools.cached_property
    def _tool_node(self):
        """(v, a) (3,) of the tool site at one node from q, q', q'' (dof,): the one definition behind the rows
        (`tool_coefficients`) and the gradient's (`tool_terms`, `tool_cotangents`)."""
        import mujoco

        if self.tool_site is None:
            raise ValueError("this robot has no tool site: load it with Robot.from_file(..., tool_site=name) for "
                             "tool_speed / tool_acceleration limits")
        mjx, mx = _mjx(), self._mjx_model
        qadr, _, template = self._constants
        site = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_SITE, self.tool_site)

        def position(q):
            d = mjx.make_data(mx).replace(qpos=template.at[qadr].set(q))
            return mjx.kinematics(mx, d).site_xpos[site]

        def node(q, dq, ddq):
            # forward mode through MJX's kinematics: J q' = d/ds p(q(s)), and its derivative along the path,
            # d/ds (J q') = J q'' + (dJ/dq q') q', without forming J or its derivative
            velocity = lambda q, dq: jax.jvp(position, (q,), (dq,))[1]
            return jax.jvp(velocity, (q, dq), (dq, ddq))

        return node

    def tool_terms(self, q, dq, ddq):
        """(v, a) of the tool site, each (..., 3), for jax arrays (..., dof), traceable and differentiable (the
        sensitivity's): its velocity is v sdot and its acceleration a sdot^2 + v sddot along a path q(s)
        (v = J q', a = J q'' + (dJ/dq q') q', J the site's translational Jacobian, world frame)."""
        shape = q.shape[:-1] + (3,)
        v, a = jax.vmap(self._tool_node)(*(a.reshape(-1, self.dof) for a in (q, dq, ddq)))
        return v.reshape(shape), a.reshape(shape)

    def tool_coefficients(self, q, dq, ddq):
        """`tool_terms` for numpy arrays (..., dof), in chunks as `coefficients`: (v, a), each (..., 3)."""
        return self._chunked(self._tool, self.chunk, q, dq, ddq)

    def inverse_coefficients(self, q, dq, ddq):
        """(m, c, g) like `coefficients` (the same definition, `_node`), traceable and differentiable (the
        sensitivity's), for jax arrays (..., dof)."""
        shape = q.shape
        m, c, g = jax.vmap(self._node)(*(a.reshape(-1, self.dof) for a in (q, dq, ddq)))
        return m.reshape(shape), c.reshape(shape), g.reshape(shape)

    def host_coefficients(self, q, dq, ddq):
        """(m, c, g) like `coefficients`, from MuJoCo C for numpy arrays (..., dof): `_node`'s passes (kinematics,
        com_pos, com_vel, rne, the joints' armature added) in MuJoCo C's functions, so no compilation; about 10 us
        a node. For the tests that need no JAX program (`headroom`); the rows' and gradients' terms are `_node`'s."""
        import mujoco

        states = [np.asarray(a, np.float64).reshape(-1, self.dof) for a in (q, dq, ddq)]
        if np.shape(q)[-1] != self.dof:
            raise ValueError(f"the robot has {self.dof} retimed joints {list(self.joint_names)}, the states have "
                             f"{np.shape(q)[-1]} columns")
        m, n, nv = self.mj_model, len(states[0]), self.mj_model.nv
        armature = np.asarray(m.dof_armature)[self.dof_index]
        d = mujoco.MjData(m)
        bias = np.empty(nv)
        out = np.empty((3, n, self.dof))  # g, m + g, c + g

        def rne(qvel, qacc, flg_acc):
            d.qvel[:], d.qacc[:] = 0.0, 0.0
            d.qvel[self.dof_index], d.qacc[self.dof_index] = qvel, qacc
            mujoco.mj_comVel(m, d)
            mujoco.mj_rne(m, d, flg_acc, bias)
            return bias[self.dof_index]

        zeros = np.zeros(self.dof)
        for k in range(n):
            d.qpos[:] = self.qpos_template
            d.qpos[self.qpos_index] = states[0][k]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            out[0, k] = rne(zeros, zeros, 0)
            out[1, k] = rne(zeros, states[1][k], 1) + armature * states[1][k]
            out[2, k] = rne(states[1][k], states[2][k], 1) + armature * states[2][k]
        g = out[0]
        return tuple(a.reshape(np.shape(q)) for a in (out[1] - g, out[2] - g, g))

    def coefficients(self, q, dq, ddq):
        """(m, c, g), each shaped like q (..., dof): tau = m sddot + c sdot^2 + g along a path q(s)."""
        return self._chunked(self._coefficients, self.chunk, q, dq, ddq)

    def coefficient_cotangents(self, q, dq, ddq, cotangent):
        """The pull-back of cotangents (of m, c, g, each (..., dof)) through `_node` to q, q', q'' (..., dof)
        each: reverse mode through MJX in a program of its own, shared by every gradient of this model (limits,
        grids and families differ only in what comes before it)."""
        return self._pull_back("coefficients", q, dq, ddq, cotangent)

    def tool_cotangents(self, q, dq, ddq, cotangent):
        """`coefficient_cotangents` for the tool site's (v, a) (cotangents (..., 3) each)."""
        return self._pull_back("tool", q, dq, ddq, cotangent)

    def _pull_back(self, name, q, dq, ddq, cotangent):
        arrays, program = (q, dq, ddq, *cotangent), self.pull_back_program(name)
        if any(isinstance(a, jax.core.Tracer) for a in arrays):  # inside a user's jit or vmap: traced into it
            return tuple(a.reshape(q.shape) for a in program.fn(*(a.reshape(-1, a.shape[-1]) for a in arrays)))
        # only the states with a cotangent (a gradient's are the nodes of its active torque or tool rows): the
        # pull-back is linear in it, so the others' is zero, and each state's result is its own (`in_chunks`)
        rows = [np.asarray(a, np.float64).reshape(-1, a.shape[-1]) for a in arrays]
        live = np.flatnonzero(np.any(np.concatenate(rows[3:], axis=1) != 0, axis=1))
        out = [np.zeros_like(a) for a in rows[:3]]
        if live.size:
            for o, p in zip(out, self._chunked(program, self.vjp_chunk, *(a[live] for a in rows))):
                o[live] = p
        return tuple(o.reshape(np.shape(q)) for o in out)

    def pull_back_program(self, name: str = "coefficients"):
        """The compiled pull-back through `_node` ("coefficients") or the tool site's node ("tool"): a
        `_cache.Program` of (q, q', q'', *cotangents) (n, width) each, shared by the robots of this model. It
        differentiates the forward program's own function (`coefficients`' or `tool_coefficients`'), the closure
        that the rows' program traced, whichever robot of the model built it."""
        forward, tag = ((self._coefficients, "coefficients") if name == "coefficients" else
                        (self._tool, f"tool-{self.tool_site}"))
        return self._shared(f"{tag}-vjp", lambda: _cache.Program(
            functools.partial(_pull, forward.fn), f"mjx-{tag}-vjp-{self.key[:16]}", compiler_options=_xla.GRADIENT))

    def _chunked(self, program, chunk, q, *rest):
        """program's outputs (..., width) for numpy arrays (..., width) (states first), in chunks of `chunk` rows
        (`_cache.in_chunks`: one compilation for every batch shape, and a state's terms whatever batch it came in)."""
        arrays = [np.asarray(a, np.float64) for a in (q, *rest)]  # numpy: no conversion to compile
        if arrays[0].shape[-1] != self.dof:
            raise ValueError(f"the robot has {self.dof} retimed joints {list(self.joint_names)}, the path has "
                             f"{arrays[0].shape[-1]} columns; pass waypoints with one column per retimed joint")
        out = _cache.in_chunks(program, chunk, [a.reshape(-1, a.shape[-1]) for a in arrays])
        return tuple(a.reshape(arrays[0].shape[:-1] + a.shape[-1:]) for a in out)

    @property
    def chunk(self) -> int:
        """States per compiled MJX call (a larger chunk suits an accelerator). On a CPU (2 cores, one executable
        for every batch): the 101 states of one path at N = 100 in 2.8 ms against 7.2 with 1024, and 25,856 (256
        paths) in 121 against 114 ms (measured ad hoc in session 19, not by a script in benchmarks/)."""
        return 256 if jax.default_backend() == "cpu" else 65536

    @property
    def vjp_chunk(self) -> int:
        """States per compiled MJX pull-back call: small on a CPU, where one path of a gradient step (N = 100) is
        101 states, and a reverse pass over padding costs as much as one over the path."""
        return 32 if jax.default_backend() == "cpu" else 65536


def _pull(terms, q, dq, ddq, *cotangent):
    """Reverse mode through `terms` (a node function vmapped over states (n, dof)): the cotangents of q, q', q''."""
    return jax.vjp(terms, q, dq, ddq)[1](tuple(cotangent))


def _friction_values(value, dof: int, name: str) -> np.ndarray:
    """A joint friction coefficient as (dof,) float64 >= 0 (None: zeros); a ValueError names a bad one."""
    v = np.zeros(dof) if value is None else np.asarray(value, np.float64)
    v = np.full(dof, float(v)) if v.ndim == 0 else v
    if v.shape != (dof,) or not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError(f"robot {name}: expected a finite value >= 0 or one per retimed joint ({dof},), got "
                         f"{np.asarray(value).tolist()}")
    return v.copy()


def _sheet_limits(m, dof: int) -> Limits:
    """Velocity/acceleration/jerk/torque/torque-rate limits stored as MJCF custom numerics `jtotp_<kind>`."""
    import mujoco

    values = {}
    for kind in ("velocity", "acceleration", "jerk", "torque", "torque_rate"):
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, f"jtotp_{kind}")
        if i >= 0:
            adr, size = m.numeric_adr[i], m.numeric_size[i]
            data = m.numeric_data[adr:adr + size]
            if size == dof:
                values[kind] = data.copy()
    return Limits(**values)
