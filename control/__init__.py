"""The paper's mathematics: plant model, dynamic controller, formation controller, references.

Pure numpy, no I/O. Installed as ``p3dx.control``.
"""
