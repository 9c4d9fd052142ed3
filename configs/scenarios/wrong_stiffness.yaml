# Sec. 6.2: the prediction model's elastic law is 20 % too stiff; the plant is unchanged.
name: wrong_stiffness
predictor:
  law: cubic
  k1: 1200.0
  k2: 120.0
