"""The paper's numbered equations, as printed, and where this project has each one.

One home for the map between the paper's printed equation numbers and its LaTeX labels (the
labels the package's docstrings cite), the section, what the equation is, where the book writes
it, and the names that implement it. The numbers are those the paper prints: its numbered
``equation``, ``align`` and ``subequations`` environments counted in order, each ``align``
line and each sub-equation of eq. (11) with its own number; unnumbered displays are not counted.

The book's *Paper map* page tables :data:`EQUATIONS`; the book's ``{paper}`` role
(``tools/paper_refs.py``) writes a reference to the paper's equations as ``paper (21)``, from a
number or a label, through :func:`printed_number`, so that the paper's numbers never read as the
book's own (which the book prints as ``(3)`` beside each of its displays, ``eq. (3)`` in text).
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["PaperEquation", "EQUATIONS", "printed_number"]


class PaperEquation(NamedTuple):
    """One numbered equation of the paper (or its one labelled unnumbered display)."""

    number: str        #: as printed ("21", "11d"), or "unnumbered"
    label: str         #: its ``\label`` without the ``eq:`` prefix, or "" if it has none
    section: str       #: the paper's section, e.g. "IV-C"
    what: str          #: what it is (MyST Markdown)
    book: str          #: where the book writes it (a MyST cross-reference)
    implemented_by: tuple[str, ...]  #: dotted names of the package that implement it


#: every numbered equation of the paper in printed order, then the labelled unnumbered display
EQUATIONS: tuple[PaperEquation, ...] = tuple(PaperEquation(n, lab, sec, what, book, tuple(names)) for n, lab, sec, what, book, names in [

    ("1", "hybrid_system_dynamics", "III-A", "kinematics, $\\dot{\\mathbf x}_Q = \\mathbf v_Q$ and the quaternion's $\\dot{\\mathbf q}$ (the book adds the paper's missing $\\frac12$)",
     "{eq}`eq-quat-kinematics`", ["eshpc.model.dynamics.dynamics_expr", "eshpc.model.so3.hamilton_plus"]),
    ("2", "quad_translation_dynamics", "III-A", "quadrotor translation", "{eq}`eq-quad-dynamics`",
     ["eshpc.model.dynamics.dynamics_expr"]),
    ("3", "quad_rotation_dynamics", "III-A", "quadrotor rotation (Euler)", "{eq}`eq-quad-dynamics`",
     ["eshpc.model.dynamics.dynamics_expr"]),
    ("4", "quad_load_geometry", "III-A", "payload position and velocity from the cable", "{eq}`eq-geometry`",
     ["eshpc.sim.initial_states.make_state"]),
    ("5", "cable-dynamics", "III-A", "cable direction dynamics", "{eq}`eq-cable-dynamics`",
     ["eshpc.model.dynamics.dynamics_expr"]),
    ("6", "", "III-A", "cable tension $f_c$", "{eq}`eq-tension`",
     ["eshpc.model.dynamics.tension_expr", "eshpc.model.dynamics.cable_tension"]),
    ("7", "", "III-B", "payload dynamics", "{eq}`eq-payload-dynamics`", ["eshpc.model.dynamics.dynamics_expr"]),
    ("8", "loadpos_in_cam_fram", "III-B", "payload in the camera frame", "{eq}`eq-camera`",
     ["eshpc.model.dynamics.camera_position_expr", "eshpc.model.dynamics.payload_in_camera"]),
    ("9", "", "III-B", "its time derivative", "{eq}`eq-camera-velocity`", ["eshpc.model.dynamics.dynamics_expr"]),
    ("10", "hybrid_dynamics_control_affine", "III-C", "state, input, control-affine form", "{eq}`eq-control-affine`",
     ["eshpc.model.dynamics.hybrid_dynamics", "eshpc.model.dynamics.control_affine"]),
    ("11a", "objective", "IV-A", "OCP cost: terminal and running ES-CLF", "{eq}`eq-ocp-cost`",
     ["eshpc.control.mpc.ocp.stage_function", "eshpc.control.mpc.ocp.stage_parts"]),
    ("11b", "dynamics", "IV-A", "OCP dynamics (discretised: RK4 per node)", "{eq}`eq-ocp-dynamics`",
     ["eshpc.control.mpc.ocp.stage_function", "eshpc.model.integrators.rk4"]),
    ("11c", "initial_condition", "IV-A", "initial state", "{eq}`eq-ocp-dynamics`",
     ["eshpc.control.mpc.rti.RtiSolver", "eshpc.control.mpc.ipopt.IpoptSolver"]),
    ("11d", "inequality_constraint_clf", "IV-A", "CLF constraint (with a slack here)", "{eq}`eq-ocp-clf`",
     ["eshpc.control.mpc.ocp.stage_function"]),
    ("11e", "inequality_constraint_cbf", "IV-A", "CBF constraint (with a slack here)", "{eq}`eq-ocp-cbf`",
     ["eshpc.control.mpc.ocp.stage_function", "eshpc.control.perception.barrier_expressions"]),
    ("12", "lyapunov_translation", "IV-B", "the hybrid ES-CLF $V = V_{x_Q} + V_q + sV_{x_L}$", "{eq}`eq-esclf`",
     ["eshpc.control.lyapunov.clf_expressions", "eshpc.control.lyapunov.clf_functions"]),
    ("13", "translation_error_quad", "IV-C", "quadrotor position and velocity errors", "{eq}`eq-tracking-errors`",
     ["eshpc.control.lyapunov.clf_expressions"]),
    ("14", "lyapunov_translation_quad", "IV-C", "$V_{x_Q}$", "{eq}`eq-esclf`", ["eshpc.control.lyapunov.clf_expressions"]),
    ("15", "lyapunov_translation_quad_inequality", "IV-C", "bounds on $V_{x_Q}$", "{eq}`eq-block-bounds`",
     ["eshpc.control.lyapunov.bound_matrices"]),
    ("16", "lyapunov_translation_quad_inequality_dot", "IV-C", "decay of $V_{x_Q}$", "{eq}`eq-block-bounds`",
     ["eshpc.control.lyapunov.bound_matrices"]),
    ("17", "", "IV-C", "attitude error $\\mathbf e_R$", "{eq}`eq-tracking-errors`", ["eshpc.model.so3.attitude_errors"]),
    ("18", "attitude_error_quad", "IV-C", "rate error $\\mathbf e_\\omega$", "{eq}`eq-tracking-errors`",
     ["eshpc.model.so3.attitude_errors"]),
    ("19", "lyapunov_rotational_quad", "IV-C", "$V_q$", "{eq}`eq-esclf`", ["eshpc.control.lyapunov.clf_expressions"]),
    ("20", "rotational_error_bounds_inertia", "IV-C", "inertia bound", "{eq}`eq-inertia-bounds`",
     ["eshpc.params.SystemParams"]),
    ("21", "rotational_error_bounds", "IV-C", "bounds on $\\Psi$ (false as printed; corrected in {eq}`eq-psi-bounds`)",
     "{eq}`eq-psi-bounds-paper`", ["eshpc.control.lyapunov.bound_matrices", "eshpc.verify.lyapunov_bounds.psi"]),
    ("22", "lyapunov_rotational_quad_inequality", "IV-C", "bounds on $V_q$ (corrected $\\underline{\\mathbf Q}_2$, $\\bar{\\mathbf Q}_2$: {eq}`eq-decay-matrices`)",
     "{eq}`eq-block-bounds`", ["eshpc.control.lyapunov.bound_matrices"]),
    ("23", "lyapunov_rotational_quad_inequality_dot", "IV-C", "decay of $V_q$ (corrected $\\mathbf W_2$: {eq}`eq-decay-matrices`)",
     "{eq}`eq-block-bounds`", ["eshpc.control.lyapunov.bound_matrices"]),
    ("24", "translation_error_load", "IV-D", "payload position and velocity errors", "{eq}`eq-tracking-errors`",
     ["eshpc.control.lyapunov.clf_expressions"]),
    ("25", "lyapunov_translation_load", "IV-D", "$V_{x_L}$", "{eq}`eq-esclf`", ["eshpc.control.lyapunov.clf_expressions"]),
    ("26", "lyapunov_translation_load_inequality", "IV-D", "bounds on $V_{x_L}$", "{eq}`eq-block-bounds`",
     ["eshpc.control.lyapunov.bound_matrices"]),
    ("27", "payload_lyapunov_derivative", "IV-D", "decay of $V_{x_L}$", "{eq}`eq-block-bounds`",
     ["eshpc.control.lyapunov.bound_matrices"]),
    ("28", "lyapunov_inequality", "IV-E", "bounds on $V$", "{eq}`eq-esclf-bounds`",
     ["eshpc.control.lyapunov.bound_matrices", "eshpc.verify.lyapunov_bounds.run_all_checks"]),
    ("29", "lyapunov_inequality_dot", "IV-E", "decay condition on $V$ (the CLF row)", "{eq}`eq-esclf-decay`",
     ["eshpc.control.lyapunov.clf_functions", "eshpc.control.mpc.ocp.stage_function"]),
    ("30", "barrier_function_perception", "IV-F", "perception barrier $h$", "{doc}`perception`",
     ["eshpc.control.perception.barrier_functions", "eshpc.control.perception.barrier_expressions"]),
    ("31", "barrier_set_condition_perception", "IV-F", "CBF condition", "{doc}`perception`",
     ["eshpc.control.perception.barrier_expressions"]),
    ("32", "", "V", "payload EKF: state and inputs", "{doc}`estimation`", ["eshpc.estimation.ekf.PayloadEKF"]),
    ("33", "", "V", "payload EKF: process model", "{doc}`estimation`", ["eshpc.estimation.ekf.PayloadEKF"]),
    ("34", "", "V", "payload EKF: measurement model", "{doc}`estimation`", ["eshpc.estimation.ekf.PayloadEKF"]),
    ("35", "slack_taut_condition_2", "V", "mode detector ($\\epsilon$ band); the plant's physical rule is {eq}`eq-switching`",
     "{doc}`estimation`", ["eshpc.estimation.detector.ModeDetector"]),
    ("unnumbered", "lyapunov_translation_load_inequality_dot", "VI-A", "decay matrices $\\mathbf W_1, \\mathbf W_2, \\mathbf W_3$ (`equation*`)",
     "{eq}`eq-decay-matrices`", ["eshpc.control.lyapunov.bound_matrices", "eshpc.control.lyapunov.paper_bound_matrices"]),
])


def printed_number(ref: str) -> str:
    """The paper's printed number of an equation given by its number ("21", "11d") or its LaTeX
    label ("rotational_error_bounds", with or without ``eq:``). Raises ``KeyError`` naming the
    closest labels when it is neither."""
    key = ref.strip().removeprefix("eq:")
    for eq in EQUATIONS:
        if key in (eq.number, eq.label) and eq.number != "unnumbered":
            return eq.number
    if any(eq.number == key + "a" for eq in EQUATIONS):  # a block of sub-equations, e.g. the OCP (11)
        return key
    if any(key == eq.label for eq in EQUATIONS):
        raise KeyError(f"paper equation {ref!r} is unnumbered in the paper; cite its section instead")
    import difflib  # local: only on the error path
    near = difflib.get_close_matches(key, [e.label for e in EQUATIONS if e.label] + [e.number for e in EQUATIONS], n=3)
    raise KeyError(f"no paper equation {ref!r}: give a printed number (1-35, 11a-11e) or a LaTeX label"
                   + (f"; did you mean {', '.join(near)}?" if near else ""))
