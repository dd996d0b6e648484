"""The rig of the paper (Tables 1 and 2) and the benchmark's experiment: the one place
their numbers are written.

Every default that comes from the ball-screw rig (the plant's truth, the controller's
nominal model, the inertia the observers assume) refers to these constants, and so
does everything that runs the benchmark's experiment (the FMUs' and the system file's
DefaultExperiment, the models' expected step, ``cosim compare`` and ``cosim sweep``,
the metrics window, the identification's step).
"""
from __future__ import annotations

from .params import param

# Table 1: ball-screw and friction model
J = 0.246         # kg m^2, inertia of motor and ball-screw
T_C = 0.088       # N m, Coulomb friction torque
T_S = 0.11        # N m, static friction torque
Q_DOT_S = 0.056   # rad/s, Stribeck velocity
SIGMA_0 = 86.4    # N m/rad, bristle stiffness
SIGMA_1 = 4.7     # N m s/rad, bristle damping
SIGMA_2 = 0.01    # N m s/rad, viscous friction: NOT in the paper, our value
K_T = 0.3         # N m/A, torque constant
K_AMP = 2.72      # A/V, amplifier gain
# Table 2: the I/O
DAC_BITS = 12                   # DR8330, 12-bit D/A
V_MAX = 10.0                    # V, D/A range +-10 V
ENCODER_PULSES = 10000          # pulses/rev (ITD 21 B14)
COUNTS_PER_REV = 4 * ENCODER_PULSES  # x4 quadrature decoding
COUNTER_BITS = 32               # PCL-833 counter width
# The benchmark's experiment (the paper's comparison made repeatable; the paper states no step or span)
STEP = 1e-3                          # s, control and communication step
STOP_TIME = 40.0                     # s, one run
WINDOW = (STOP_TIME / 2, STOP_TIME)  # s, the metrics window: the second half (the adaptation's start excluded)


def inertia(description: str, default: float = J):
    """A field that is an inertia (kg m^2, positive): the plant's, or one a model assumes."""
    return param(default, "kg.m2", description, gt=0.0)
