"""Logged runs in the rig's own formats: DAQ file readers and the sidecar's channel map (docs/design.md §3.1).

:mod:`pneuid.daq.units` (the units a channel may carry), :mod:`pneuid.daq.readers` (the channels of a
CSV, MATLAB ``.mat`` v5/v7.3, LabVIEW TDMS or ASAM MDF4 file, each with its unit and time base),
:mod:`pneuid.daq.channels` (the sidecar's ``[channels]`` table: which channel is which contract column,
in what unit, and the resampling onto one uniform step) sit below :func:`pneuid.data.load_run`, which
applies them; :mod:`pneuid.daq.inspect` (``pneuid inspect``) sits above it. The readers of the binary
formats need the optional packages of ``pip install "pneuid[daq]"`` (h5py, npTDMS, asammdf).
"""
