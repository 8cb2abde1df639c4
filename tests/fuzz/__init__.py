"""The fuzz harness: small valid files of every format, hundreds of mutants of each, and every
mutant through ``metadeform deform`` under a memory limit and a timeout.

* :mod:`fuzz.seeds`: the valid seed files, written by the format's own library (laspy, copclib,
  pye57) or byte by byte (PLY, PCD, OBJ, OFF, STL, npy, npz, text), each with a spec that moves
  some of its points and the structural offsets a cut should hit;
* :mod:`fuzz.mutants`: byte flips, deletions, insertions, cuts at every structural boundary and at
  random offsets, appended bytes and header fields edited (counts, sizes, offsets, scales, poses);
* :mod:`fuzz.strict`: independent readers (laspy and its CopcReader, pye57, pypcd4, trimesh, numpy,
  and strict parsers of PLY, OBJ, OFF, STL and text written here) that say whether a file is whole
  and how many points (and faces, elements) it declares;
* :mod:`fuzz.driver`: one process imports metadeform, then forks a child per mutant that runs
  :func:`metadeform.cli.main` under the limits; every outcome is classified (``CLASSES``);
* ``python tests/fuzz/run.py``: the full-size run, its counts and reproducers;
  ``tests/fuzz/test_fuzz.py``: the CI-sized run (``slow``).
"""
