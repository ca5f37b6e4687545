"""Free-gait parameters (SPEC §2, thesis 3.11): one typed, validated dataclass.

The thesis prints the transfer speeds as "m/s" (V_1 = 100, V_2 = 300, V_3 = 100); they are
mm/s. Heights H_1, H_3 are printed negative (downwards in the body frame); here they are
positive magnitudes: lift H_1 and maximum descent H_3.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GaitParams:
    """Parameters of ``FreeGait``. SI units; bounds checked by ``validate()``.

    Stability and transfer (thesis 3.3, 3.6, 3.11):

    - ``me_min`` ME_min [m] (def. 3.1), (0, 0.3]: floor of the stability margin. 0.05.
    - ``lift_height`` H_1 [m] (eq. 3.9), (0, 0.3]: phase-1 lift. 0.13.
    - ``max_descent`` H_3 [m] (eq. 3.12), (0, 0.5]: longest phase-3 descent; phase 2 ends
      H_3/2 above the estimated ground, so H_3/2 must exceed the terrain uncertainty I_T. 0.20.
    - ``lift_speed`` V_1 [m/s] (eq. 3.9), > 0: 0.10.
    - ``move_speed`` V_2 [m/s] (eq. 3.10), > 0: 0.30.
    - ``descent_speed`` V_3 [m/s] (eq. 3.12), > 0: 0.10.
    - ``transfer_time`` [s], > 0: the typical transfer time that turns the body speed into
      R_e (3.7: "R_e se calcula estimando un tiempo típico de transferencia"). It must exceed
      the worst-case transfer H_1/V_1 + t_2 + H_3/V_3 or condition 6 (eq. 3.25) never holds;
      4.2 s = 1.3 + 0.9 + 2.0.
    - ``terrain_uncertainty`` I_T [m] (eq. 3.8), >= 0 and < H_3/2: used when the terrain map
      gives none. 0.01.

    Foothold search (3.9):

    - ``k_ev`` [-] (eq. 3.26), [0, 10]: weight of ME_t against C in Ev. 0.01.
    - ``n_candidates`` N (Fig. 3.7), [1, 200]: candidate footholds per leg. 15.

    Body motion (3.8):

    - ``kp_vv`` Kp_vv [1/s] (eq. 3.18), [0, 10]: height control gain. 0.5.
    - ``kp_level`` Kp_φ = Kp_θ [1/s] (eq. 3.19), [0, 10]: levelling gain. 0.5.
    - ``body_height`` H_m [m] (eq. 3.18), or None = ``SILO6.standing_height``.

    Turning (3.10) and safety:

    - ``min_turn_radius`` [m], >= 0: circular turns tighter than this use the spinning rules
      (3.10.2: "radios excesivamente pequeños"). 0.3.
    - ``failed_zone_radius`` / ``failed_zone_safety`` [m]: forbidden zone declared where a
      touchdown failed (3.9.3). 0.025 / 0.05.
    """

    me_min: float = 0.05
    lift_height: float = 0.13
    max_descent: float = 0.20
    lift_speed: float = 0.10
    move_speed: float = 0.30
    descent_speed: float = 0.10
    transfer_time: float = 4.2
    terrain_uncertainty: float = 0.01
    k_ev: float = 0.01
    n_candidates: int = 15
    kp_vv: float = 0.5
    kp_level: float = 0.5
    body_height: float | None = None
    min_turn_radius: float = 0.3
    failed_zone_radius: float = 0.025
    failed_zone_safety: float = 0.05

    @property
    def t1(self) -> float:
        """Phase-1 duration H_1/V_1 [s] (eq. 3.9 divided by V_CH)."""
        return self.lift_height / self.lift_speed

    @property
    def t3(self) -> float:
        """Longest phase-3 duration H_3/V_3 [s] (eq. 3.12 divided by V_CH)."""
        return self.max_descent / self.descent_speed

    def validate(self) -> GaitParams:
        """Raise ``ValueError`` naming the first parameter out of bounds; return self."""
        checks: list[tuple[str, float, float, float]] = [
            ("me_min", self.me_min, 1e-6, 0.3),
            ("lift_height", self.lift_height, 1e-4, 0.3),
            ("max_descent", self.max_descent, 1e-4, 0.5),
            ("lift_speed", self.lift_speed, 1e-4, 2.0),
            ("move_speed", self.move_speed, 1e-4, 5.0),
            ("descent_speed", self.descent_speed, 1e-4, 2.0),
            ("transfer_time", self.transfer_time, 1e-3, 120.0),
            ("terrain_uncertainty", self.terrain_uncertainty, 0.0, 0.25),
            ("k_ev", self.k_ev, 0.0, 10.0),
            ("n_candidates", self.n_candidates, 1, 200),
            ("kp_vv", self.kp_vv, 0.0, 10.0),
            ("kp_level", self.kp_level, 0.0, 10.0),
            ("min_turn_radius", self.min_turn_radius, 0.0, 100.0),
            ("failed_zone_radius", self.failed_zone_radius, 0.0, 1.0),
            ("failed_zone_safety", self.failed_zone_safety, 0.0, 2.0),
        ]
        for name, value, lo, hi in checks:
            if not (lo <= value <= hi):  # also rejects NaN
                raise ValueError(f"GaitParams.{name} must be in [{lo}, {hi}], got {value}")
        if not isinstance(self.n_candidates, int):
            raise ValueError(f"GaitParams.n_candidates must be an int, got {self.n_candidates!r}")
        if not self.max_descent / 2 > self.terrain_uncertainty:
            raise ValueError(
                "GaitParams.max_descent: H_3/2 must exceed terrain_uncertainty I_T "
                f"(3.6.1), got H_3 = {self.max_descent}, I_T = {self.terrain_uncertainty}"
            )
        if self.failed_zone_safety < self.failed_zone_radius:
            raise ValueError("GaitParams.failed_zone_safety must be >= failed_zone_radius")
        if self.body_height is not None and not (0.05 <= self.body_height <= 0.6):
            raise ValueError(f"GaitParams.body_height must be in [0.05, 0.6], got "
                             f"{self.body_height}")
        return self
