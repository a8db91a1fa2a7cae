"""Transports to the DSP/DAQ board and the wire protocol they speak."""
