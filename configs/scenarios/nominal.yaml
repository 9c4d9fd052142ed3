# Sec. 6.1: the prediction model knows the plant exactly.
name: nominal
