# Report sec. 6, case 2 (swing up)
name: case2
q_start: [-pi/2, 0]
q_goal: [pi/2, 0]
