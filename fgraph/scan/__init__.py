"""Gaussian chains as associative scans: the element form of a factor between two variables of one
dimension and its operator (:mod:`~fgraph.scan.elements`), the prefix and suffix scans that combine
sequences of them (:mod:`~fgraph.scan.scans`), and the scans from a source and into a sink that give the
forward and backward messages on every link (:mod:`~fgraph.scan.carry`).

Below the inference layer: the time-parallel chains (:mod:`fgraph.chain`) and the long paths of a tree's
batched plan (:mod:`fgraph.inference.paths`) both scan with it.
"""
