"""The experiments layer: protocols built on the core, arguments checked on entry, typed results.

``cv`` (splits, and cross-validation of any :class:`jaxknn.predict.Predictor`), ``knn`` (the
k-NN as a predictor; ``predict_plan``), ``evaluate`` (the paper's experiment at one setting),
``sweep`` (grids from one search), ``tuning`` (optax against a grid on held-out rows),
``baselines`` (the reference predictors beside the k-NN), ``summary`` (what ``info`` and
``predict`` say of a dataset or a plan), ``training`` (the learned predictor trained, scored on
the k-NN's splits and predicting a plan), ``simulation`` (a dataset simulated from a plan or a
swarm), ``checks`` (the argument checks).
"""
