"""The paper's methods (R_1, R_0, GD_a, GD_r, L2C, plus ULA) as presets of one RADIUM loop.

Every method runs the same rounds x steps x chains (the same sample budget, as the paper compares them); they
differ only in the kernel and its flags. Task-level choices can be set with `method._replace(...)`.
"""

from __future__ import annotations

from typing import NamedTuple


class Method(NamedTuple):
    """Which kernel and flags a method uses for both populations.

    kernel: "langevin" (radium_core.samplers) or "reinforce" (radium_core.reinforce).
    use_noise False means noise-free gradient ascent (GD) in every round.
    quench: whether the run's quench_rounds apply (repair chains; prediction chains too
    unless quench_dps_only). quench_dps_only defaults to True as in the research code.
    """

    name: str
    kernel: str
    use_gradients: bool
    use_mh: bool
    use_noise: bool
    predict: bool
    repair: bool
    quench: bool
    quench_dps_only: bool = True
    description: str = ""

    @property
    def moves_without_noise(self) -> bool:
        """Gradient ascent (GD): its step adapts on a MALA proposal, not on its own move."""
        return self.kernel == "langevin" and self.use_gradients and not self.use_noise


METHODS: dict[str, Method] = {
    "r1": Method("r1", "langevin", use_gradients=True, use_mh=True, use_noise=True, predict=True,
                 repair=True, quench=True, description="RADIUM R_1: MALA on both populations"),
    "r0": Method("r0", "langevin", use_gradients=False, use_mh=True, use_noise=True, predict=True,
                 repair=True, quench=False, description="RADIUM R_0: gradient-free RMH, no quench"),
    "gd_a": Method("gd_a", "langevin", use_gradients=True, use_mh=False, use_noise=False, predict=True,
                   repair=True, quench=False,
                   description="GD_a: alternating gradient ascent, adversarial counterexamples"),
    "gd_r": Method("gd_r", "langevin", use_gradients=True, use_mh=False, use_noise=False, predict=False,
                   repair=True, quench=False,
                   description="GD_r: gradient ascent against the fixed initial prior phis"),
    "l2c": Method("l2c", "reinforce", use_gradients=False, use_mh=False, use_noise=True, predict=True,
                  repair=True, quench=False, description="L2C: REINFORCE with a moving baseline, both sides"),
    "predict": Method("predict", "langevin", use_gradients=True, use_mh=True, use_noise=True,
                      predict=True, repair=False, quench=True,
                      description="prediction only: r1's MALA failure chains against a fixed policy"),
    "ula": Method("ula", "langevin", use_gradients=True, use_mh=False, use_noise=True, predict=True,
                  repair=True, quench=True, description="ULA: R_1 without the MH correction"),
}


def get_method(name: str) -> Method:
    """The preset called `name`; a ValueError lists the allowed names."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; allowed: {', '.join(METHODS)}") from None
