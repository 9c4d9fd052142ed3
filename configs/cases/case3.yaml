# A set point that loads both joints: from hanging to the arm stretched horizontally
# (g(q_d) = 17.7 Nm on joint 1, 3.9 Nm on joint 2: both inside the soft first segment of the
# harmonic drive, where the rated linear prior believes the joints stiffer than they are).
name: case3
q_start: [-pi/2, 0]
q_goal: [0, 0]
