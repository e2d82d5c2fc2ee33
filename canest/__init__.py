"""canest: online vehicle state and parameter estimation from CAN signals (Albinsson 2015).

Data flow: sources (``canest.io``) → decode (``canest.decode``) → signal bus (``canest.signals``) →
estimators (``canest.estimators``) → sinks (``canest.io`` MCAP writer, ``canest.gateway`` CAN TX).
"""

__version__ = "0.1.0"
