"""Studies that re-run parts of the pipeline under a controlled change of its inputs.

- :mod:`placecam.studies.rig_calibration`: the rig calibration of rigs.txt perturbed by
  known amounts, maps and localization re-run per level, every policy evaluated.
"""
