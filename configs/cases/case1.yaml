# Report sec. 6, case 1 (start at rest at the static equilibrium of q_start)
name: case1
q_start: [0, 0]
q_goal: [pi/4, pi/4]
