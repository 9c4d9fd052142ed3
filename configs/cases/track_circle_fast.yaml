# Tracking: the same circle at 1 s per lap (tip speed 1.26 m/s; the feedforward peaks ~56 Nm)
name: circle_fast
reference: {kind: circle, center: [1.2, 0.6], radius: 0.2, period: 1.0, ramp: 0.5, elbow: up}
