"""jaxknn: predict which robots of an astrobot swarm reach their targets.

The method is the weighted, neighbourhood-localised k-NN of Macktoobian, Basciani, Gillet and
Kneib, "Data-Driven Convergence Prediction of Astrobots Swarms".
"""

__version__ = "0.1.0"
