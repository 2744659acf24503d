r"""The PID cascade as C99 code for a flight controller (thesis section 6.1, future work 4).

:func:`export_c` writes ``quadlab_controller.h`` and ``quadlab_controller.c`` for a
scenario's controller exactly as quadlab simulates it: the same parameters (packed by
:func:`quadlab._engine.layout.pack_cascade`, read through the layout's named offsets), the
same operations in the same order as the engine's kernels of the law
(:mod:`quadlab._engine.ctrl_cascade`: ``pid_kernel``, ``cascade_kernel``, which
:func:`quadlab.controllers.pid.pid_step` and :func:`quadlab.controllers.cascade.cascade_step`
call) (discretisation, derivative filter,
set-point weights, anti-windup, output limits, the position loop with its heading rotation
and tilt limit, the hover feed-forward and tilt compensation), and the mixer with the rotor
limits. No dynamic memory, no mutable globals: the parameters are ``static const``, the
state lives in the caller's ``quadlab_controller_t``. Double precision by default;
``precision="float"`` writes the same API in single precision.

API::

    typedef struct { quadlab_real s[6][3]; int started; } quadlab_controller_t;
    void quadlab_controller_init(quadlab_controller_t *c);
    void quadlab_controller_step(quadlab_controller_t *c, const quadlab_real x[12],
                                 const quadlab_real ref[6], quadlab_real u[4]);
    void quadlab_mixer(const quadlab_real u[4], quadlab_real w[4]);

``x`` is the state in the thesis order in the scenario's frame, ``ref`` the references
``[x, y, z, phi, theta, psi]`` (entries of inactive loops are ignored; with the position loop
on, ``phi`` and ``theta`` come from it), ``u`` the command ``U1..U4``; one call per control
period from ``init``; with the scenario's bumpless start (``[controller] bumpless``, the
default) the first ``step`` after ``init`` starts every loop at its equilibrium at that
measurement, as the engine does. ``quadlab_mixer`` gives the rotor speeds (rad/s) for a
command, each clipped to ``[w_min, w_max]``.

:class:`CController` compiles the exported files with the system C compiler and runs them
through ``ctypes`` as a quadlab :class:`~quadlab.controllers.base.Controller`, so that a
scenario can be flown with the exported code in the loop (``quadlab simulate
--controller-c DIR``).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine.layout import (
    CAS_ACTIVE,
    CAS_BUMPLESS,
    CAS_G,
    CAS_M,
    CAS_PID,
    CAS_TILT_COMP,
    CAS_TILT_MAX,
    N_PID,
    PID_AW,
    PID_B,
    PID_C,
    PID_CD,
    PID_CI,
    PID_H,
    PID_KB,
    PID_KD,
    PID_KI,
    PID_KP,
    PID_N,
    PID_UMAX,
    PID_UMIN,
    pack_cascade,
)
from .._version import __version__
from ..controllers.cascade import LOOPS, CascadeGains
from ..errors import InputError
from ..frames import frame_signs
from ..mixer import mixing_matrix

__all__ = ["export_c", "CController", "ExportError", "C_FLAGS", "compile_shared",
           "controller_digest", "STATUS"]

#: Flags the generated code compiles with, warnings as errors (the tests use them).
C_FLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror")
_FIELDS = (("kp", PID_KP), ("ki", PID_KI), ("kd", PID_KD), ("n", PID_N), ("b", PID_B),
           ("c", PID_C), ("umin", PID_UMIN), ("umax", PID_UMAX), ("kb", PID_KB),
           ("ci", PID_CI), ("cd", PID_CD), ("aw", PID_AW), ("h", PID_H))


#: The statuses the exported step and mixer return.
STATUS = {0: "QUADLAB_OK", 1: "QUADLAB_BAD_INPUT", 2: "QUADLAB_BAD_OUTPUT"}


class ExportError(InputError):
    """A scenario whose controller cannot be exported, or a compiler that is missing."""


#: The range of a normal single-precision number: a literal beyond it is refused for
#: ``--float`` (an overflow is an error of the compiler's -Werror, a subnormal loses digits).
FLT_MAX = 3.4028234663852886e38
FLT_MIN = 1.1754943508222875e-38


def _lit(v: float, single: bool, what: str = "a controller parameter") -> str:
    v = float(v)
    if math.isinf(v):
        return "-QL_INF" if v < 0 else "QL_INF"
    if math.isnan(v):
        raise ExportError(f"{what} is NaN")
    if single and (abs(v) > FLT_MAX or 0.0 < abs(v) < FLT_MIN):
        raise ExportError(
            f"{what} = {v!r} is outside the range of a float ({FLT_MIN:.4g} to {FLT_MAX:.4g} in "
            "magnitude): export in double precision (without --float), or rescale the gains "
            "or the vehicle")
    text = repr(v)
    if "e" not in text and "." not in text:
        text += ".0"
    return text + ("f" if single else "")


def controller_digest(scenario: Any) -> str:
    """A short digest of what the exported code computes: the packed gains, active loops,
    options, frame and mixer of the scenario's PID cascade (compare an export with a
    scenario).
    """
    v = scenario.vehicle
    packed = pack_cascade(scenario.controller, v.m, v.g, scenario.frame)
    h = hashlib.sha256()
    for a in (packed, mixing_matrix(v, scenario.frame),
              np.array([v.w_min, v.w_max])):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(scenario.frame.encode())
    return h.hexdigest()[:16]


def _header(scenario: Any, single: bool, summary: str) -> str:
    real = "float" if single else "double"
    bumpless_note = ("; the next step\n * starts every loop at its equilibrium at its measurement "
                     "(bumpless)" if scenario.controller.bumpless else "")
    return f"""/* quadlab_controller.h: the PID cascade of quadlab scenario '{scenario.name}'.
 *
{summary}
 *
 * Generated by quadlab {__version__}; C99, no dynamic memory, no mutable globals.
 */
#ifndef QUADLAB_CONTROLLER_H
#define QUADLAB_CONTROLLER_H

#ifdef __cplusplus
extern "C" {{
#endif

typedef {real} quadlab_real;

/* What the controller was generated for: the world frame and the control period (s). */
#define QUADLAB_FRAME "{scenario.frame}"
#define QUADLAB_PERIOD {scenario.controller.h!r}
/* quadlab.deploy.export_c.controller_digest of the gains, loops, options and mixer exported */
#define QUADLAB_DIGEST "{controller_digest(scenario)}"

/* The controller's state: [integrator, derivative filter, previous derivative input] of the
 * loops x, y, z, roll, pitch, yaw (in that order), and whether the first step has started
 * them (the bumpless start). */
typedef struct {{
    quadlab_real s[6][3];
    int started;
}} quadlab_controller_t;

/* Zero every integrator, filter and previous error (the simulation's start){bumpless_note}. */
void quadlab_controller_init(quadlab_controller_t *c);

/* What a step or the mixer returns. QUADLAB_BAD_INPUT: an entry of x or ref that the
 * controller reads (or of u, for the mixer) is a NaN or an infinity; QUADLAB_BAD_OUTPUT: the
 * command or the new state came out non-finite (an overflow). In both cases the output is
 * the safe command below and the controller's state is left as it was (no integrator takes
 * the bad value in); the caller decides what follows (a failsafe, a landing). Compile
 * without -ffast-math (-ffinite-math-only), under which the compiler may drop the checks. */
#define QUADLAB_OK 0
#define QUADLAB_BAD_INPUT 1
#define QUADLAB_BAD_OUTPUT 2

/* One control period: state x (thesis order: x, x', y, y', z, z', phi, phi', theta, theta',
 * psi, psi'; SI, the scenario's frame), references ref = [x, y, z, phi, theta, psi];
 * writes the command u = [U1 (N), U2 (N), U3 (N), U4 (N m)]. On a status other than
 * QUADLAB_OK, u is the hover command [m g, 0, 0, 0]. */
int quadlab_controller_step(quadlab_controller_t *c, const quadlab_real x[12],
                            const quadlab_real ref[6], quadlab_real u[4]);

/* Rotor speeds (rad/s) for a command u, each clipped to [w_min, w_max]; for a non-finite u
 * (QUADLAB_BAD_INPUT) the speeds of the hover command [m g, 0, 0, 0]. */
int quadlab_mixer(const quadlab_real u[4], quadlab_real w[4]);

#ifdef __cplusplus
}}
#endif

#endif /* QUADLAB_CONTROLLER_H */
"""


def _source(scenario: Any, gains: CascadeGains, single: bool, summary: str) -> str:
    vehicle = scenario.vehicle
    packed = pack_cascade(gains, vehicle.m, vehicle.g, scenario.frame)
    sigma, _ = frame_signs(scenario.frame)
    minv = np.linalg.inv(mixing_matrix(vehicle, scenario.frame))
    f = "f" if single else ""
    def L(v: float, what: str = "a constant of the controller") -> str:  # noqa: N802
        return _lit(v, single, what)

    params = []
    for i, name in enumerate(LOOPS):
        vals = ", ".join(L(packed[CAS_PID + i * N_PID + k], f"the {name} loop's {field}")
                         for field, k in _FIELDS)
        params.append(f"    {{{vals}}}, /* {name} */")
    minv_rows = ",\n".join("    {" + ", ".join(
        L(v, f"the inverse mixing matrix's entry ({r + 1}, {k + 1}) (from b, d, l)")
        for k, v in enumerate(row)) + "}" for r, row in enumerate(minv))
    on = {name: packed[CAS_ACTIVE + i] == 1.0 for i, name in enumerate(LOOPS)}
    body = []
    body.append(f"    quadlab_real phi_d = ref[3], theta_d = ref[4], uz = {L(0.0)}, u1, raw;")
    if packed[CAS_BUMPLESS] != 0.0:
        body.append("""    if (!c->started) {
        int i;
        for (i = 0; i < 6; ++i) {
            ql_pid_start(&QL_PID[i], c->s[i], x[QL_LOOP_COL[i]]);
        }
        c->started = 1;
    }""")
    if on["x"]:
        body.append("""    {
        const quadlab_real ax = ql_pid(&QL_PID[0], c->s[0], ref[0], x[0], &raw);
        const quadlab_real ay = ql_pid(&QL_PID[1], c->s[1], ref[1], x[2], &raw);
        ql_tilt_setpoints(ax, ay, x[10], &phi_d, &theta_d);
    }""")
    if on["z"]:
        body.append("    uz = ql_pid(&QL_PID[2], c->s[2], ref[2], x[4], &raw);")
    body.append("    u1 = QL_M * QL_G + uz;")
    if packed[CAS_TILT_COMP] != 0.0:
        body.append(f"""    {{
        quadlab_real tilt = QL_COS(x[6]) * QL_COS(x[8]);
        if (tilt < {L(0.5)}) {{
            tilt = {L(0.5)};
        }}
        u1 = u1 / tilt;
    }}""")
    body.append("    u[0] = u1;")
    for k, (name, ref, col) in enumerate((("roll", "phi_d", 6), ("pitch", "theta_d", 8),
                                          ("yaw", "ref[5]", 10)), start=1):
        i = LOOPS.index(name)
        if on[name]:
            body.append(f"    u[{k}] = ql_pid(&QL_PID[{i}], c->s[{i}], {ref}, x[{col}], &raw);")
        else:
            body.append(f"    u[{k}] = {L(0.0)};")
    if not on["x"]:
        body.append("    (void)phi_d;\n    (void)theta_d;")
    body.append("    (void)raw;")
    step_body = "\n".join(body)
    # the entries of x and ref the step reads: a non-finite one is refused before any state
    used_x: set[int] = set()
    used_ref: set[int] = set()
    for loop, xs, refs in (("x", (0, 2, 10), (0, 1)), ("z", (4,), (2,)), ("yaw", (10,), (5,)),
                           ("roll", (6,), () if on["x"] else (3,)),
                           ("pitch", (8,), () if on["x"] else (4,))):
        if on[loop]:
            used_x.update(xs)
            used_ref.update(refs)
    if packed[CAS_TILT_COMP] != 0.0:
        used_x.update((6, 8))
    checks = ([f"isfinite(x[{i}])" for i in sorted(used_x)]
              + [f"isfinite(ref[{i}])" for i in sorted(used_ref)])
    input_check = "\n          && ".join(
        " && ".join(checks[i:i + 4]) for i in range(0, len(checks), 4)) or "1"
    tilt_max = L(packed[CAS_TILT_MAX], "tilt_max")
    mass, g = L(packed[CAS_M], "the mass m"), L(packed[CAS_G], "g")
    w2_min, w2_max = L(vehicle.w_min ** 2, "w_min^2"), L(vehicle.w_max ** 2, "w_max^2")
    position_constants = (
        f"static const quadlab_real QL_SIGMA = {L(sigma)};  /* +1 ENU (z up), -1 NED */\n"
        f"static const quadlab_real QL_TILT_MAX = {tilt_max};  /* rad, the position "
        "loop's set-points */") if on["x"] else "/* no position loop */"
    position_helpers = """static quadlab_real ql_clip(quadlab_real v, quadlab_real lo,
                            quadlab_real hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

/* quadlab's tilt_setpoints: the hover linearisation at heading psi inverted, clipped */
static void ql_tilt_setpoints(quadlab_real ax, quadlab_real ay, quadlab_real psi,
                              quadlab_real *phi_d, quadlab_real *theta_d)
{
    const quadlab_real c = QL_COS(psi);
    const quadlab_real s = QL_SIN(psi);
    *theta_d = ql_clip(QL_SIGMA * (c * ax + s * ay) / QL_G, -QL_TILT_MAX, QL_TILT_MAX);
    *phi_d = ql_clip(QL_SIGMA * (s * ax - c * ay) / QL_G, -QL_TILT_MAX, QL_TILT_MAX);
}

""" if on["x"] else ""
    start_helper = """/* pid_start: the PID's equilibrium at the measurement y (u = 0 at r = y) */
static void ql_pid_start(const ql_pid_params *p, quadlab_real s[3], quadlab_real y)
{
    const quadlab_real ed = p->c * y - y;
    s[0] = -(p->kp * (p->b * y - y));
    s[1] = p->kd * ed;
    s[2] = ed;
}

/* the measured state's column of each loop: x, y, z, phi, theta, psi */
static const int QL_LOOP_COL[6] = {0, 2, 4, 6, 8, 10};

""" if packed[CAS_BUMPLESS] != 0.0 else ""
    return f"""/* quadlab_controller.c: see quadlab_controller.h.
 *
{summary}
 *
 * Every operation follows quadlab's kernels (quadlab/_engine/ctrl_cascade.py: pid_kernel,
 * cascade_kernel) in the same order, so that a
 * compiler that does not contract a*b+c into fused multiply-adds (-ffp-contract=off, or no
 * FMA unit) reproduces quadlab's commands to the last bits in double precision.
 */
#include <math.h>

#include "quadlab_controller.h"

#define QL_INF ((quadlab_real)INFINITY)
#define QL_COS cos{f}
#define QL_SIN sin{f}
#define QL_SQRT sqrt{f}

typedef struct {{
    quadlab_real kp, ki, kd, n, b, c, umin, umax, kb, ci, cd, aw, h;
}} ql_pid_params;

/* x, y, z, roll, pitch, yaw: gains, filter (n = 0: none), set-point weights, output limits,
 * back-calculation gain, integrator and filter discretisation (0 forward Euler, 1 backward,
 * 0.5 Tustin), anti-windup (0 none, 1 clamping, 2 back-calculation), sample time */
static const ql_pid_params QL_PID[6] = {{
{chr(10).join(params)}
}};

static const quadlab_real QL_M = {mass};        /* controller's mass, kg */
static const quadlab_real QL_G = {g};        /* controller's g, m/s^2 */
{position_constants}
static const quadlab_real QL_W2_MIN = {w2_min};
static const quadlab_real QL_W2_MAX = {w2_max};
/* w^2 = QL_MINV U (the inverse of the mixing matrix U = M w^2) */
static const quadlab_real QL_MINV[4][4] = {{
{minv_rows}
}};

static quadlab_real ql_pid(const ql_pid_params *p, quadlab_real s[3], quadlab_real r,
                           quadlab_real y, quadlab_real *u_unsat)
{{
    const quadlab_real h = p->h;
    const quadlab_real e = r - y;
    const quadlab_real ed = p->c * r - y;
    const quadlab_real up = p->kp * (p->b * r - y);
    const quadlab_real ui = s[0] + p->ci * p->ki * h * e;
    quadlab_real ud, new_sd, u, u_sat, di;
    if (p->n > {L(0.0)}) {{
        ud = p->n * (p->kd * ed - s[1]) / ({L(1.0)} + p->n * h * p->cd);
        new_sd = s[1] + h * ud;
    }} else {{
        ud = p->kd * (ed - s[2]) / h;
        new_sd = s[1];
    }}
    u = up + ui + ud;
    u_sat = u;
    if (u_sat > p->umax) {{
        u_sat = p->umax;
    }} else if (u_sat < p->umin) {{
        u_sat = p->umin;
    }}
    di = p->ki * h * e;
    if (p->aw == {L(1.0)}) {{
        if (u_sat != u && di * (u - u_sat) > {L(0.0)}) {{
            di = {L(0.0)};
        }}
    }} else if (p->aw == {L(2.0)}) {{
        di += h * p->kb * (u_sat - u);
    }}
    s[0] = s[0] + di;
    s[1] = new_sd;
    s[2] = ed;
    *u_unsat = u;
    return u_sat;
}}

{start_helper}{position_helpers}void quadlab_controller_init(quadlab_controller_t *c)
{{
    int i, j;
    for (i = 0; i < 6; ++i) {{
        for (j = 0; j < 3; ++j) {{
            c->s[i][j] = {L(0.0)};
        }}
    }}
    c->started = 0;
}}

static void ql_step(quadlab_controller_t *c, const quadlab_real x[12],
                    const quadlab_real ref[6], quadlab_real u[4])
{{
{step_body}
}}

/* The safe command of a refused step: the hover thrust, no moments. */
static void ql_safe(quadlab_real u[4])
{{
    u[0] = QL_M * QL_G;
    u[1] = {L(0.0)};
    u[2] = {L(0.0)};
    u[3] = {L(0.0)};
}}

static int ql_finite4(const quadlab_real v[4])
{{
    return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]) && isfinite(v[3]);
}}

static int ql_finite_state(const quadlab_controller_t *c)
{{
    int i;
    for (i = 0; i < 6; ++i) {{
        if (!(isfinite(c->s[i][0]) && isfinite(c->s[i][1]) && isfinite(c->s[i][2]))) {{
            return 0;
        }}
    }}
    return 1;
}}

int quadlab_controller_step(quadlab_controller_t *c, const quadlab_real x[12],
                            const quadlab_real ref[6], quadlab_real u[4])
{{
    quadlab_controller_t next = *c;
    if (!({input_check})) {{
        ql_safe(u);
        return QUADLAB_BAD_INPUT;
    }}
    ql_step(&next, x, ref, u);
    if (!ql_finite4(u) || !ql_finite_state(&next)) {{
        ql_safe(u);
        return QUADLAB_BAD_OUTPUT;
    }}
    *c = next;
    return QUADLAB_OK;
}}

int quadlab_mixer(const quadlab_real u_in[4], quadlab_real w[4])
{{
    int k, status = QUADLAB_OK;
    quadlab_real u[4];
    for (k = 0; k < 4; ++k) {{
        u[k] = u_in[k];
    }}
    if (!ql_finite4(u)) {{
        ql_safe(u);
        status = QUADLAB_BAD_INPUT;
    }}
    for (k = 0; k < 4; ++k) {{
        quadlab_real w2 = QL_MINV[k][0] * u[0] + QL_MINV[k][1] * u[1] + QL_MINV[k][2] * u[2]
                          + QL_MINV[k][3] * u[3];
        if (w2 < QL_W2_MIN) {{
            w2 = QL_W2_MIN;
        }} else if (w2 > QL_W2_MAX) {{
            w2 = QL_W2_MAX;
        }}
        if (w2 < {L(0.0)}) {{
            w2 = {L(0.0)};
        }}
        w[k] = QL_SQRT(w2);
    }}
    return status;
}}
"""


def _summary(scenario: Any, gains: CascadeGains, single: bool) -> str:
    lines = [f" * Scenario '{scenario.name}' of {scenario.source or 'the API'}; vehicle "
             f"'{scenario.vehicle.name}' (m = {scenario.vehicle.m:g} kg), frame "
             f"{scenario.frame}; control period h = {gains.h:g} s; "
             f"{'single' if single else 'double'} precision.",
             f" * Active loops: {', '.join(gains.loops)}; tilt compensation "
             f"{'on' if gains.tilt_compensation else 'off'}; position-loop tilt limit "
             f"{gains.tilt_max:g} rad; "
             f"{'bumpless start' if gains.bumpless else 'zero start'}.",
             " * Gains (parallel form u = Kp (b r - y) + Ki I(z) (r - y) + Kd N/(1 + N I(z)) "
             "(c r - y)):"]
    for name in gains.loops:
        g = gains.loop(name)
        lines.append(f" *   {name:<5} kp {g.kp:.10g}, ki {g.ki:.10g}, kd {g.kd:.10g}, n "
                     f"{'none' if g.n is None else format(g.n, '.10g')}, b {g.b:g}, c "
                     f"{g.c:g}, limits [{g.u_min:g}, {g.u_max:g}], anti-windup "
                     f"{g.anti_windup}, integrator {g.integrator}, filter {g.filter_method}")
    return "\n".join(lines)


def export_c(scenario: Any, out_dir: str | Path, *, precision: str = "double"
             ) -> tuple[Path, Path]:
    """Write ``quadlab_controller.h`` and ``.c`` for the scenario's PID cascade.

    Raises
    ------
    ExportError
        If the scenario's controller is not the PID cascade, a constant does not fit the
        precision, or a file cannot be written.
    OutputError
        A write that failed for the machine's reason (a full disk): exit status 4.
    """
    if precision not in ("double", "float"):
        raise ExportError(f"precision must be 'double' or 'float', got {precision!r}")
    from ..config.scenarios import Scenario

    if not isinstance(scenario, Scenario):
        raise ExportError(f"scenario must be a quadlab.Scenario (quadlab.load_scenarios(...)"
                          f"[0]), got {type(scenario).__name__}")
    if not isinstance(out_dir, (str, Path)):
        raise ExportError(f"out_dir must be a folder name, got {type(out_dir).__name__}")
    gains = scenario.controller
    if scenario.controller_type != "pid" or not isinstance(gains, CascadeGains):
        raise ExportError(f"only the PID cascade is exported to C; scenario '{scenario.name}' "
                          f"uses '{scenario.controller_type}'")
    single = precision == "float"
    summary = _summary(scenario, gains, single)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        h = out / "quadlab_controller.h"
        c = out / "quadlab_controller.c"
        h.write_text(_header(scenario, single, summary), encoding="utf-8")
        c.write_text(_source(scenario, gains, single, summary), encoding="utf-8")
    except OSError as exc:
        from ..outputs import write_error

        machine = write_error(exc, f"export c: {out}")  # a full disk: exit status 4
        if machine is not None:
            raise machine from None
        raise ExportError(f"cannot write the C files into {out}: {exc}") from None
    return h, c


def compile_shared(src_dir: str | Path, out: str | Path | None = None,
                   extra_flags: tuple[str, ...] = ()) -> Path:
    """Compile an exported controller into a shared library with the system C compiler
    (``cc``), warnings as errors; returns the library's path.
    """
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        raise ExportError("no C compiler found (cc, gcc or clang on the PATH)")
    src = Path(src_dir) / "quadlab_controller.c"
    if not src.exists():
        raise ExportError(f"{src_dir}: no quadlab_controller.c (write it with quadlab export c)")
    digest = hashlib.sha256(src.read_bytes() + (Path(src_dir) / "quadlab_controller.h")
                            .read_bytes()).hexdigest()[:16]
    lib = Path(out) if out is not None else Path(tempfile.gettempdir()) / (
        f"quadlab_controller_{digest}.so")
    cmd = [cc, *C_FLAGS, "-O2", "-ffp-contract=off", "-fPIC", "-shared", *extra_flags,
           str(src), "-o", str(lib), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ExportError(f"the C compiler failed ({' '.join(cmd)}):\n{proc.stderr}")
    return lib


class CController:
    """An exported controller, compiled and loaded through ctypes, as a quadlab Controller.

    ``step(t, x, reference)`` calls ``quadlab_controller_step``; ``reset()`` calls
    ``quadlab_controller_init``; :meth:`mixer` calls ``quadlab_mixer``.
    """

    def __init__(self, src_dir: str | Path) -> None:
        header = (Path(src_dir) / "quadlab_controller.h")
        if not header.exists():
            raise ExportError(f"{src_dir}: no quadlab_controller.h (write it with quadlab "
                              "export c)")
        text = header.read_text(encoding="utf-8")
        self.single = "typedef float quadlab_real;" in text
        frame = re.search(r'#define QUADLAB_FRAME "(\w+)"', text)
        period = re.search(r"#define QUADLAB_PERIOD ([0-9.eE+-]+)", text)
        if frame is None or period is None:
            raise ExportError(f"{header}: not a header written by quadlab export c")
        self.frame = frame.group(1)
        self.period = float(period.group(1))
        digest = re.search(r'#define QUADLAB_DIGEST "(\w+)"', text)
        self.digest = digest.group(1) if digest else None
        self.lib_path = compile_shared(src_dir)
        self._lib = ctypes.CDLL(str(self.lib_path))
        real = ctypes.c_float if self.single else ctypes.c_double
        self._real = real
        self._dtype = np.float32 if self.single else np.float64
        class _State(ctypes.Structure):
            _fields_ = [("s", real * 18), ("started", ctypes.c_int)]

        self._state = _State()
        ptr = ctypes.POINTER(real)
        self._lib.quadlab_controller_init.argtypes = [ctypes.c_void_p]
        self._lib.quadlab_controller_step.argtypes = [ctypes.c_void_p, ptr, ptr, ptr]
        self._lib.quadlab_controller_step.restype = ctypes.c_int
        self._lib.quadlab_mixer.argtypes = [ptr, ptr]
        self._lib.quadlab_mixer.restype = ctypes.c_int
        #: The status of the last step and of the last mixer call (``QUADLAB_OK`` = 0, 1 a
        #: non-finite input, 2 a non-finite command: see :data:`STATUS`).
        self.status = self.mixer_status = 0
        self.reset()

    def _ptr(self, a: NDArray) -> Any:
        return a.ctypes.data_as(ctypes.POINTER(self._real))

    def reset(self) -> None:
        """Back to the initial state."""
        self._lib.quadlab_controller_init(ctypes.byref(self._state))

    def step(self, t: float, x: ArrayLike, reference: ArrayLike) -> NDArray[np.float64]:
        """``U`` from the exported code."""
        xa = np.ascontiguousarray(x, dtype=self._dtype)
        ra = np.ascontiguousarray(reference, dtype=self._dtype)
        u = np.zeros(4, dtype=self._dtype)
        self.status = self._lib.quadlab_controller_step(ctypes.byref(self._state),
                                                        self._ptr(xa), self._ptr(ra),
                                                        self._ptr(u))
        return u.astype(np.float64)

    def mixer(self, u: ArrayLike) -> NDArray[np.float64]:
        """Rotor speeds from the exported mixer, rad/s."""
        ua = np.ascontiguousarray(u, dtype=self._dtype)
        w = np.zeros(4, dtype=self._dtype)
        self.mixer_status = self._lib.quadlab_mixer(self._ptr(ua), self._ptr(w))
        return w.astype(np.float64)
