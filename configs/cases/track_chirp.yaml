# Tracking: a 0.01 rad chirp about case 1's set point, 0.5 -> 7 Hz in 4 s: through the first
# elastic resonance of the Table 1 arm at pi/4 (5.5 Hz; the second is at 8.4 Hz)
name: chirp
q_goal: [pi/4, pi/4]
reference: {kind: chirp, t_start: 0.1, amplitude: 0.01, f0: 0.5, f1: 7.0, chirp_time: 4.0, ramp: 0.5}
