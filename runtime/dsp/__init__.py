"""Numpy reference DSP chain: ADC -> range-Doppler -> virtual channels -> RA map."""

from .beamform import ChainConstants, beamform, chain_constants, mean_magnitude
from .ddm import ddm_decode, doppler_power, full_tx0_bins, gap_tx0_bins
from .ra_map import (
    METHODS,
    ceiling_db,
    log_compress,
    range_azimuth,
    range_azimuth_masked,
    range_doppler,
)
from .spectra import FFT_BACKEND, fft_window, fft_workers, set_fft_workers, window_name

__all__ = [
    "FFT_BACKEND",
    "METHODS",
    "ChainConstants",
    "beamform",
    "ceiling_db",
    "chain_constants",
    "ddm_decode",
    "doppler_power",
    "fft_window",
    "fft_workers",
    "full_tx0_bins",
    "gap_tx0_bins",
    "log_compress",
    "mean_magnitude",
    "range_azimuth",
    "range_azimuth_masked",
    "range_doppler",
    "set_fft_workers",
    "window_name",
]
