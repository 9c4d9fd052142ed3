# A 3R set point (configs/robot/3r.yaml): from the arm stretched along +x to a folded pose
name: 3r_case1
q_start: [0, 0, 0]
q_goal: [pi/4, pi/4, pi/4]
