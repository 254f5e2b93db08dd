"""Parameters of the control law: one frozen value per agent.

A run has one ``ControlParams`` (its scenario's ``[controller]``); an agent of a
heterogeneous team may set its own values of ``OWN_KEYS`` (its bounds, gains and sensing
distance), and its law is the run's with those replaced (``agent.spec.RunSpec.control_of``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

METHODS = ("rvf", "rpa", "none")
SWITCHES = ("step", "smooth")
# What an agent may set for itself (docs/heterogeneous.md): every other value of the law is
# the run's. Nothing here is another agent's: agent i's term needs only its own values.
OWN_KEYS = ("M1", "M2", "a_max", "eta", "epsilon", "D")


@dataclass(frozen=True)
class ControlParams:
    """Everything the control law (8)-(13) and the Section 4 bound need.

    ``epsilon`` is already resolved to a number (a scenario's "auto" is turned into Theorem 2's
    bound times a margin by the scenario loader).
    """

    method: str = "rvf"
    D: float = 1.0  # sensing distance
    d: float = 0.5  # safety distance
    M1: float = 0.9  # bound of sigma_1
    M2: float = 2.0  # bound of sigma_2
    eta: float = 1.0  # [1/s], eq. (10)
    epsilon: float = 29.0  # RVF gain, eq. (12)
    alpha: float = 0.0  # M1bar = M1 + alpha (Proposition 1)
    a_max: float = 2.0  # Section 4 norm bound [m/s^2]
    a_max_enabled: bool = True
    rpa_gain: float = 1.0  # k of the repulsive potential comparison
    saturation: str = "hard"  # "hard" (L = M) or "smooth" (L < M), Definition 3
    saturation_linear_fraction: float = 0.8  # L / M for the smooth saturation
    switch: str = "step"  # delta_ij: "step" (eq. 13) or "smooth" over a band inside D
    switch_band: float = 0.2  # [m], width of the smooth switch's band: [D - band, D]

    @property
    def M1bar(self) -> float:
        return self.M1 + self.alpha

    def to_dict(self) -> dict:
        return asdict(self)
