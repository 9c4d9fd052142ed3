# The oracle: the prediction model knows the plant's harmonic-drive law exactly.
name: hd_oracle
