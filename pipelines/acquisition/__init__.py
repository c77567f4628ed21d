"""Acquisition: moving a PI hexapod pose by pose and reading the sensors (the calibration loop).

The only package that talks to hardware, and the only one importing ``pipython`` (PI's GCS client)
or ``nidaqmx`` (NI's DAQ driver), both inside the functions that need them, so nothing else in
microdisp requires them.

- :mod:`~pipelines.acquisition.bench`: the twin bench, a hexapod and sensors backed by the
  digital twin (pipelines.simulation): where the platform really goes, what each sensor reads.
- :mod:`~pipelines.acquisition.gcs_server`: a GCS 2.0 controller on loopback TCP backed by the
  twin bench, with faults on demand, so PI's own client is tested end to end.
- :mod:`~pipelines.acquisition.hexapod`: the hexapod adapter, written against PIPython's API.
- :mod:`~pipelines.acquisition.daq`: DAQ adapters behind one Protocol (twin, TDMS, NI-DAQmx).
- :mod:`~pipelines.acquisition.journal`: the append-only journal that makes a run resumable.
- :mod:`~pipelines.acquisition.loop`: the acquisition loop (``microdisp acquire``).
"""
