"""The experiments layer: protocols built on the core, returning typed results.

``cv`` (repeated random splits and the cross-validated confusion counts), ``sweep`` (the
threshold grid), ``baselines`` (the reference predictors reported beside the k-NN).
"""
