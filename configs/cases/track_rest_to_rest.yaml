# Tracking: case 1's move (0 -> pi/4 per joint) as a 7th-order rest-to-rest polynomial in 1 s
name: rest_to_rest
q_start: [0, 0]
q_goal: [pi/4, pi/4]
reference: {kind: rest_to_rest, t_start: 0.1, move_time: 1.0, order: 7}
