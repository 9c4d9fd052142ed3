"""Learning the elastic torque psi(q - theta) (report sec. 4, 6.3, 6.4).

Modules (each imported on use; importing this package imports nothing heavy):

* :mod:`.excitation`: excitation of the true plant (open-loop references, sines, pulses) and
  the measurement model.
* :mod:`.dataset`: labels from the motor equation psi = B thetaddot + D thetadot - tau,
  collection, the dataset HDF5 file.
* :mod:`.gp`: scikit-learn GP fit, export to plain data, the posterior in numpy.
* :mod:`.gp_law`: ``GPLaw``, the GP mean as a CasADi expression whose data enter through a
  fixed-size parameter vector (a retrain changes numbers, not the solver).
* :mod:`.nn`: one-hidden-layer MLP fit, export, ``NNLaw``.
* :mod:`.models`: the model HDF5 file (GP and NN as data, never pickles).
* :mod:`.evaluate`: prediction error along held-out trajectories, learning curves GP vs NN.
* :mod:`.online`: ``OnlineLearner``, retraining while the robot moves.
* :mod:`.commands`: ``collect`` and ``train``, the jobs behind the CLI, and ``is_current``.
* :mod:`.loading`: ``load_law`` and ``make_online_learner`` for the closed loop.

Configs live in :mod:`flexjoint.config.learning`; file errors are
:class:`flexjoint.io.h5.FileFormatError`.
"""
