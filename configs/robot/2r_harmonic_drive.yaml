# The Table 1 2R arm with harmonic-drive joints (flexjoint.model.elastic.HarmonicDriveLaw): the
# three-segment torsional stiffness of the catalogues, scaled to our rated stiffness 1000
# Nm/rad and rated torque 100 Nm. Soft below t1 (550 Nm/rad), stiffer up to t2, rated above.
n_links: 2
mass: 1.0
length: 1.0
com: 0.4
inertia: 1.0
motor_inertia: 1.0
motor_mass: 0.0
damping_link: 10.0
damping_motor: 10.0
gravity: 9.81
elastic:
  law: harmonic_drive
  k1: 550.0          # [Nm/rad] below t1 (0.55 K3)
  k2: 880.0          # [Nm/rad] between t1 and t2 (0.88 K3)
  k3: 1000.0         # [Nm/rad] above t2: the rated stiffness
  t1: 20.0           # [Nm] 0.2 of the rated torque
  t2: 70.0           # [Nm] 0.7 of the rated torque
  smooth: 0.1        # breaks smoothed over ~0.1 of the first break deflection (3.6 mrad)
