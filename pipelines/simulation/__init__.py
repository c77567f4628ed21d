"""The digital twin: hexapod, calibration plane, sensors, tracker, CMM → dataset folders."""
