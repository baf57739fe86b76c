"""Index layout of the flat arrays the compiled integrator works on.

Python code uses named fields (`Subject`, `LegState`); only the compiled kernels and the
packers next to them use these indices. One place defines them, so they never drift. The
indices (P_*, SEG_*, PAS_*, MUS_*, X_*, STATE_BASE) are private to `fesloop.leg`: elsewhere
parameters are addressed by name (`fesloop.leg.parameters.ParameterSpace`), the parameter
vector is read through `fesloop.leg.equations` and states through `fesloop.leg.state`
(`LegState`, `joint_angles`, ...); tests/test_parameters.py checks this.

State vector x (length STATE_BASE + effect states):
    0 hip_angle, 1 knee_angle (rad, flexion positive),
    2 hip_velocity, 3 knee_velocity (rad/s),
    4..7 activation A of the muscles in MUSCLES order (-),
    8..11 activation rate dA/dt (1/s),
    12.. effect states, in the order the subject's effects are listed.
"""

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")
JOINTS = ("hip", "knee")
N_MUSCLES = 4

# --- state vector ---------------------------------------------------------------------------
X_HIP_ANGLE = 0
X_KNEE_ANGLE = 1
X_HIP_VELOCITY = 2
X_KNEE_VELOCITY = 3
X_ACTIVATION = 4  # 4 entries
X_ACTIVATION_RATE = 8  # 4 entries
STATE_BASE = 12

# --- parameter vector -----------------------------------------------------------------------
P_GRAVITY = 0
SEG_MASS, SEG_LENGTH, SEG_COM, SEG_INERTIA = 0, 1, 2, 3
P_THIGH = 1
P_SHANK = 5
PAS_VISCOSITY = 6  # after c1..c6
P_PASSIVE_HIP = 9
P_PASSIVE_KNEE = 16
MUS_NATURAL_FREQUENCY, MUS_DELAY, MUS_A0, MUS_A1, MUS_A2, MUS_B1, MUS_B2 = range(7)
MUS_COUNT = 7
P_MUSCLES = 23
P_COUNT = P_MUSCLES + N_MUSCLES * MUS_COUNT  # 51

# which joint each muscle crosses (0 hip, 1 knee) and the sign of its torque in the flexion
# direction of that joint (+1 flexor, -1 extensor): Eq. 6
MUSCLE_JOINT = (0, 0, 1, 1)
MUSCLE_FLEXION_SIGN = (1.0, -1.0, 1.0, -1.0)
