"""Numpy reference DSP chain: ADC -> range-Doppler -> virtual channels -> RA map."""
