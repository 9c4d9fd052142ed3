"""Learning the elastic torque psi(q - theta) (report sec. 4, 6.3, 6.4; issue 6).

Modules (each imported on use; importing this package imports nothing heavy):

* :mod:`flexjoint.learning.config`: validated ``collect`` / ``train`` configs.
* :mod:`flexjoint.learning.dataset`: excitation of the true plant, labels from the motor
  equation psi = B thetaddot + D thetadot - tau, the dataset HDF5 file.
* :mod:`flexjoint.learning.gp`: scikit-learn GP fit, export to plain data, ``GPLaw`` (the GP
  mean as a CasADi expression whose data enter through a fixed-size parameter vector).
* :mod:`flexjoint.learning.nn`: one-hidden-layer MLP fit, export, ``NNLaw``.
* :mod:`flexjoint.learning.models`: the model HDF5 file (GP and NN as data, never pickles).
* :mod:`flexjoint.learning.evaluate`: prediction error along held-out trajectories, learning
  curves GP vs NN, ``full`` vs ``per_joint``.
* :mod:`flexjoint.learning.online`: ``OnlineLearner``, retraining while the robot moves.
* :mod:`flexjoint.learning.commands`: ``collect`` and ``train``, the whole jobs behind the CLI,
  and ``is_current`` (is an output up to date with its config?).
* :mod:`flexjoint.learning.loading`: ``load_law`` and ``make_online_learner`` for the closed
  loop.
* :mod:`flexjoint.learning.errors`: ``FileFormatError`` (= ``LearningFileError``), the one-line
  error for bad dataset / model files. :mod:`flexjoint.learning.h5io`: atomic HDF5 writing.
"""
