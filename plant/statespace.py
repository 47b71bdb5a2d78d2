"""State-space form of the table model (seed eqs. 35-37, with seed-notes item 1 applied).

State x = [q, q'] with q = [z_c, phi_x, phi_y]. Inputs are the actuator forces u (4), the base
displacement d (4) and base velocity d' (4) under the springs. The seed's eq. (35) drops the
inverse mass matrix on the inputs; here B = [0; M^-1 Fu] and the acceleration outputs carry
the feedthrough M^-1 Fu (seed-notes item 1).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from avis.plant.model import TableMatrices, build_matrices
from avis.plant.parameters import TableParameters

if TYPE_CHECKING:  # python-control (with matplotlib and scipy.signal: ~1 s) only for to_control()
    import control

#: Output sets the model provides. ``actuator_accel`` are the collocated sensors of the runtime
#: (section 6.2.2); ``spring_accel`` the sensors of the model updating (section 5).
OutputName = Literal[
    "actuator_accel", "spring_accel", "generalized_accel", "actuator_disp", "spring_disp", "generalized_disp"
]
InputName = Literal["u", "d", "dd"]

OUTPUT_NAMES: tuple[str, ...] = (
    "actuator_accel",
    "spring_accel",
    "generalized_accel",
    "actuator_disp",
    "spring_disp",
    "generalized_disp",
)


@dataclass(frozen=True)
class TableStateSpace:
    """Continuous-time model x' = A x + B_u u + B_d d + B_dd d'.

    Attributes
    ----------
    A : ndarray, shape (6, 6)
    B_u, B_d, B_dd : ndarray, shape (6, 4)
        Input matrices for actuator force [N], base displacement [m], base velocity [m/s].
    matrices : TableMatrices
        The second-order matrices the model was built from.
    """

    A: np.ndarray
    B_u: np.ndarray
    B_d: np.ndarray
    B_dd: np.ndarray
    matrices: TableMatrices

    @property
    def B(self) -> np.ndarray:
        """All inputs side by side, [u, d, d'], shape (6, 12)."""
        return np.hstack([self.B_u, self.B_d, self.B_dd])

    def output(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Output matrices (C, D) of one output set; D has 12 columns for [u, d, d'].

        Accelerations come from q'' = M^-1 (-K q - D q' + Fu u + Fd d + Fdd d') (eq. 20), so
        they have feedthrough from all inputs; displacements have none.

        Parameters
        ----------
        name : str
            One of OUTPUT_NAMES: ``<where>_<kind>`` with where ``actuator``, ``spring`` or
            ``generalized`` and kind ``accel`` or ``disp``.

        Returns
        -------
        C : (n_out, 6) array
            State to output; n_out is 3 for ``generalized_*`` and 4 otherwise.
        D : (n_out, 12) array
            Feedthrough from [u [N], d [m], d' [m/s]]; zero for displacements.
        """
        m = self.matrices
        maps = {"actuator": m.T_actuator, "spring": m.T_spring, "generalized": np.eye(3)}
        where, _, kind = name.partition("_")
        if where not in maps or kind not in ("accel", "disp"):
            raise ValueError(f"unknown output {name!r}; known: {', '.join(OUTPUT_NAMES)}")
        T = maps[where]
        if kind == "disp":
            return np.hstack([T, np.zeros_like(T)]), np.zeros((T.shape[0], 12))
        return T @ self.A[3:, :], T @ self.B[3:, :]

    def to_control(self, output: str = "actuator_accel", inputs: tuple[str, ...] = ("u",)) -> control.StateSpace:
        """A python-control StateSpace for the chosen inputs and output set, with signal names.

        Parameters
        ----------
        output : str
            Output set, one of OUTPUT_NAMES (see :meth:`output`).
        inputs : tuple of str
            Input groups in order: ``u`` actuator forces [N], ``d`` base displacement [m],
            ``dd`` base velocity [m/s] under the springs, four channels each.

        Returns
        -------
        control.StateSpace
            Six states; inputs named ``u1``..``u4`` (``d1``.., ``dd1``..), outputs ``y1``..
            for ``actuator_accel``, ``ys1``.. for ``spring_accel``, ``qdd1``.. for
            ``generalized_accel`` and the output set's name with the index otherwise.
        """
        import control

        C, Dfull = self.output(output)
        cols = {"u": slice(0, 4), "d": slice(4, 8), "dd": slice(8, 12)}
        blocks = {"u": self.B_u, "d": self.B_d, "dd": self.B_dd}
        B = np.hstack([blocks[i] for i in inputs])
        D = np.hstack([Dfull[:, cols[i]] for i in inputs])
        in_names = [f"{i}{j}" for i in inputs for j in range(1, 5)]
        prefix = {"actuator_accel": "y", "spring_accel": "ys", "generalized_accel": "qdd"}.get(output, output)
        out_names = [f"{prefix}{j}" for j in range(1, C.shape[0] + 1)]
        return control.ss(self.A, B, C, D, inputs=in_names, outputs=out_names, states=6)


def state_space(p: TableParameters) -> TableStateSpace:
    """Build the state-space model of eq. (35) with the inverse mass matrix applied.

    Parameters
    ----------
    p : TableParameters
        The table model.

    Returns
    -------
    TableStateSpace
        A = [[0, I], [-M^-1 K, -M^-1 D]] and B_u, B_d, B_dd = [0; M^-1 F] (seed-notes item 1).
    """
    m = build_matrices(p)
    Minv = np.linalg.inv(m.M)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Minv @ m.K, -Minv @ m.D]])

    def lift(F: np.ndarray) -> np.ndarray:
        return np.vstack([np.zeros((3, F.shape[1])), Minv @ F])

    return TableStateSpace(A=A, B_u=lift(m.Fu), B_d=lift(m.Fd), B_dd=lift(m.Fdd), matrices=m)
