# Planar 2R arm with nonlinear elastic joints: report Table 1.
# Per-joint values may be a scalar (same for every joint) or a list of n_links values.
n_links: 2
mass: 1.0            # [kg] link mass m
length: 1.0          # [m] link length l
com: 0.4             # [m] CoM distance d from the joint, along the link
inertia: 1.0         # [kg m^2] link Izz about the CoM (Table 1: I = I_3x3)
motor_inertia: 1.0   # [kg m^2] rotor inertia B about its spin axis (Table 1: B = I_3x3)
motor_mass: 0.0      # [kg] rotor mass at joint i (Table 1 gives none)
damping_link: 10.0   # [Nm s/rad] D on the link velocities (eq. 12)
damping_motor: 10.0  # [Nm s/rad] D on the motor velocities (eq. 13)
gravity: 9.81        # [m/s^2] along -y; q1 is measured from the +x axis, q2 relative
elastic:
  law: cubic         # psi(z) = k1 z + k2 z^3, z = q - theta (eq. 38)
  k1: 1000.0         # [Nm/rad]
  k2: 100.0          # [Nm/rad^3]
