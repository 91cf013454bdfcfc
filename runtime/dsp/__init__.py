"""Numpy reference DSP chain: ADC -> range-Doppler -> virtual channels -> RA map."""

from .beamform import ChainConstants, beamform, chain_constants, mean_magnitude
from .ddm import ddm_decode, doppler_power, full_tx0_bins, gap_tx0_bins
from .ra_map import (
    METHODS,
    log_compress,
    range_azimuth,
    range_azimuth_masked,
    range_doppler,
)
from .spectra import FFT_BACKEND, doppler_fft, fft_window, range_fft, remove_dc, windowed_fft

__all__ = [
    "FFT_BACKEND",
    "METHODS",
    "ChainConstants",
    "beamform",
    "chain_constants",
    "ddm_decode",
    "doppler_fft",
    "doppler_power",
    "fft_window",
    "full_tx0_bins",
    "gap_tx0_bins",
    "log_compress",
    "mean_magnitude",
    "range_azimuth",
    "range_azimuth_masked",
    "range_doppler",
    "range_fft",
    "remove_dc",
    "windowed_fft",
]
