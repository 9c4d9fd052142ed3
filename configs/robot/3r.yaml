# A 3R arm with the Table 1 link and joint parameters (the derivation is the same for any n).
n_links: 3
mass: [1.0, 1.0, 0.5]
length: [1.0, 1.0, 0.5]
com: [0.4, 0.4, 0.2]
inertia: 1.0
motor_inertia: 1.0
elastic: {law: cubic, k1: 1000.0, k2: 100.0}
