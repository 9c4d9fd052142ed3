# Tracking (issue 15): the 2R tip around a circle of 0.2 m about (1.2, 0.6) m, 4 s per lap,
# from rest (0.5 s time warp); the arm starts at rest on the circle (q from the path)
name: circle_slow
reference: {kind: circle, center: [1.2, 0.6], radius: 0.2, period: 4.0, ramp: 0.5, elbow: up}
