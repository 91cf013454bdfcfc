"""Rain and a wet road at the radar's carrier: attenuation, volume backscatter, ground bounce.

- **Attenuation**: ITU-R P.838-3 specific attenuation ``gamma = k R^alpha`` dB/km, with k
  and alpha from the Recommendation's fitted curves in log10(f) (its Tables 1-4; horizontal
  or vertical polarisation on a horizontal path). A return travels the path twice.
- **Backscatter**: rain is volume clutter. Its volume reflectivity eta (m^2/m^3) is the
  Mie backscatter cross-section of water spheres (Bohren and Huffman, *Absorption and
  Scattering of Light by Small Particles*, 1983, the BHMIE series) summed over the
  Marshall-Palmer drop sizes, ``N(D) = 8000 exp(-4.1 R^-0.21 D)`` m^-3 mm^-1 (Marshall and
  Palmer, J. Meteor. 1948). At 77 GHz the big drops are not small against the 3.9 mm
  wavelength, so the Rayleigh form ``pi^5 |K|^2 Z / lambda^4`` with ``Z = 200 R^1.6``
  (Doviak and Zrnic, *Doppler Radar and Weather Observations*) overestimates it; the bench
  shows both. The same sum of Mie extinction gives a specific attenuation to hold against
  P.838's. The returns are many weak points spread uniformly in the
  beam's volume: a resolution cell's volume grows as R^2 and its echo falls as R^-4, so
  the clutter power per cell falls as R^-2 (20 dB per decade), and they move with the air
  (static, plus a turbulence spread of ``velocity_spread_mps``).
- **Wet road**: water in the asphalt's texture makes the road a better mirror: the
  Fresnel reflection coefficient (horizontal polarisation) of water at 77 GHz (Liebe,
  Hufford and Manabe's double-Debye model, Int. J. Infrared mm Waves 1991: eps = 8.8 - 15.9j
  at 20 C) against dry asphalt (eps about 3.2 - 0.1j) scales the ground bounce's reflection
  coefficient, and the diffuse road backscatter drops (``conditions.WetRoad``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt

from deeperradar.hwconfig.errors import ConfigError

from .conditions import Rain

FloatArray = npt.NDArray[np.float64]

# ITU-R P.838-3 Tables 1-4: (a_j, b_j, c_j) per term, then (m, c).
_P838 = {
    "kh": (
        ((-5.33980, -0.10008, 1.13098), (-0.35351, 1.26970, 0.45400),
         (-0.23789, 0.86036, 0.15354), (-0.94158, 0.64552, 0.16817)),
        (-0.18961, 0.71147),
    ),
    "kv": (
        ((-3.80595, 0.56934, 0.81061), (-3.44965, -0.22911, 0.51059),
         (-0.39902, 0.73042, 0.11899), (0.50167, 1.07319, 0.27195)),
        (-0.16398, 0.63297),
    ),
    "ah": (
        ((-0.14318, 1.82442, -0.55187), (0.29591, 0.77564, 0.19822),
         (0.32177, 0.63773, 0.13164), (-5.37610, -0.96230, 1.47828),
         (16.1721, -3.29980, 3.43990)),
        (0.67849, -1.95537),
    ),
    "av": (
        ((-0.07771, 2.33840, -0.76284), (0.56727, 0.95545, 0.54039),
         (-0.20238, 1.14520, 0.26809), (-48.2991, 0.791669, 0.116226),
         (48.5833, 0.791459, 0.116479)),
        (-0.053739, 0.83433),
    ),
}  # fmt: skip
MARSHALL_PALMER = (200.0, 1.6)  # Z = a R^b, mm^6/m^3 with R in mm/h
K_WATER_SQ = 0.93  # |K|^2 of water, the radar-meteorology convention
EPS_WATER_77GHZ = complex(8.8, -15.9)
EPS_ASPHALT = complex(3.2, -0.1)


def _p838_fit(name: str, f_ghz: float) -> float:
    terms, (m, c) = _P838[name]
    x = math.log10(f_ghz)
    return sum(a * math.exp(-(((x - b) / w) ** 2)) for a, b, w in terms) + m * x + c


def p838_coefficients(f_ghz: float, polarisation: str = "h") -> tuple[float, float]:
    """(k, alpha) of ITU-R P.838-3 at ``f_ghz`` (1-1000 GHz), horizontal path."""
    if not 1.0 <= f_ghz <= 1000.0 or polarisation not in ("h", "v"):
        raise ConfigError(f"P.838 needs 1 <= f <= 1000 GHz and 'h' or 'v', got {f_ghz}")
    return 10.0 ** _p838_fit("k" + polarisation, f_ghz), _p838_fit("a" + polarisation, f_ghz)


def specific_attenuation_db_per_km(
    f_ghz: float, rate_mm_h: float, polarisation: str = "h"
) -> float:
    """One-way specific attenuation of rain, ``k R^alpha`` dB/km (ITU-R P.838-3)."""
    k, alpha = p838_coefficients(f_ghz, polarisation)
    return float(k * rate_mm_h**alpha)


def two_way_amplitude(range_m: FloatArray, wavelength_m: float, rain: Rain) -> FloatArray:
    """Amplitude factor (same shape as ``range_m``) of the rain on the path out and back."""
    f_ghz = 299_792_458.0 / wavelength_m / 1e9
    db = 2.0 * specific_attenuation_db_per_km(f_ghz, rain.rate_mm_h) * np.asarray(range_m) / 1e3
    out: FloatArray = 10.0 ** (-db / 20.0)
    return out


def rayleigh_reflectivity(wavelength_m: float, rate_mm_h: float) -> float:
    """eta (m^2/m^3) in the Rayleigh limit, ``pi^5 |K|^2 Z / lambda^4``, Z = 200 R^1.6."""
    a, b = MARSHALL_PALMER
    z_m6 = a * rate_mm_h**b * 1e-18  # mm^6/m^3 -> m^6/m^3
    return float(math.pi**5 * K_WATER_SQ * z_m6 / wavelength_m**4)


def mie_efficiencies(x: float, m: complex) -> tuple[float, float]:
    """(Q_ext, Q_back) of a sphere of size parameter ``x = pi D / lambda`` and refractive
    index ``m`` (imaginary part > 0), by the BHMIE series (Bohren and Huffman, App. A)."""
    nstop = int(x + 4.0 * x ** (1.0 / 3.0) + 2.0)
    y = m * x
    nmx = int(max(nstop, abs(y))) + 15
    d = np.zeros(nmx + 1, dtype=np.complex128)  # log-derivative, by downward recurrence
    for n in range(nmx, 0, -1):
        d[n - 1] = n / y - 1.0 / (d[n] + n / y)
    psi0, psi1, chi0, chi1 = math.cos(x), math.sin(x), -math.sin(x), math.cos(x)
    xi1 = complex(psi1, -chi1)
    ext, back = 0.0, 0j
    for n in range(1, nstop + 1):
        psi = (2 * n - 1) / x * psi1 - psi0
        chi = (2 * n - 1) / x * chi1 - chi0
        xi = complex(psi, -chi)
        da, db = d[n] / m + n / x, m * d[n] + n / x
        an = (da * psi - psi1) / (da * xi - xi1)
        bn = (db * psi - psi1) / (db * xi - xi1)
        ext += (2 * n + 1) * (an + bn).real
        back += (2 * n + 1) * (-1) ** n * (an - bn)
        psi0, psi1, chi0, chi1, xi1 = psi1, psi, chi1, chi, complex(psi, -chi)
    return 2.0 * ext / x**2, abs(back) ** 2 / x**2


@functools.lru_cache(maxsize=64)
def mie_rain(wavelength_m: float, rate_mm_h: float) -> tuple[float, float]:
    """(eta m^2/m^3, one-way specific attenuation dB/km) of Marshall-Palmer rain by Mie."""
    m = complex(EPS_WATER_77GHZ.real, -EPS_WATER_77GHZ.imag) ** 0.5  # Im > 0 for BHMIE
    lam = 4.1 * rate_mm_h**-0.21  # mm^-1
    d_mm = np.arange(0.05, 8.0, 0.05)  # drop diameters, bins of 0.05 mm
    n_d = 8000.0 * np.exp(-lam * d_mm) * 0.05  # drops per m^3 in each bin
    area = np.pi * (d_mm * 1e-3 / 2.0) ** 2  # m^2
    q = np.array([mie_efficiencies(math.pi * di * 1e-3 / wavelength_m, m) for di in d_mm])
    eta = float(np.sum(q[:, 1] * area * n_d))
    att = float(np.sum(q[:, 0] * area * n_d)) * 10.0 * math.log10(math.e) * 1e3
    return eta, att


def volume_reflectivity(wavelength_m: float, rate_mm_h: float) -> float:
    """Rain's radar cross-section per unit volume, eta (m^2/m^3): Mie, Marshall-Palmer."""
    return mie_rain(wavelength_m, rate_mm_h)[0]


def rain_volume_points(
    rng: np.random.Generator,
    rain: Rain,
    wavelength_m: float,
    max_range_m: float,
    half_fov_rad: float,
    half_elevation_rad: float,
    n_points: int = 1500,
) -> tuple[FloatArray, FloatArray]:
    """Rain drops as ``n_points`` scatterers uniform in the beam's volume (1 m to the maximum
    range, +-``half_fov_rad`` in azimuth, +-``half_elevation_rad`` in elevation):
    positions (K, 3) in the radar frame and RCS (K,) m^2, each holding eta x its volume
    share, with a Rayleigh (exponential) fluctuation as many drops add incoherently."""
    r0, r1 = 1.0, max_range_m
    rng_m = np.cbrt(rng.uniform(r0**3, r1**3, n_points))  # uniform in volume: density ~ R^2
    az = rng.uniform(-half_fov_rad, half_fov_rad, n_points)
    el = np.arcsin(
        rng.uniform(-math.sin(half_elevation_rad), math.sin(half_elevation_rad), n_points)
    )
    volume = (r1**3 - r0**3) / 3.0 * 2.0 * half_fov_rad * 2.0 * math.sin(half_elevation_rad)
    rcs = volume_reflectivity(wavelength_m, rain.rate_mm_h) * volume / n_points
    rcs_k = rcs * rng.exponential(1.0, n_points)
    pos = np.stack(
        [rng_m * np.cos(el) * np.cos(az), rng_m * np.cos(el) * np.sin(az), rng_m * np.sin(el)], 1
    )
    return pos, rcs_k


def fresnel_h(eps: complex, grazing_rad: float) -> float:
    """|Gamma| of a flat half-space of permittivity ``eps``, horizontal polarisation."""
    s, c2 = math.sin(grazing_rad), math.cos(grazing_rad) ** 2
    root = complex(eps - c2) ** 0.5
    return abs((s - root) / (s + root))


def wet_reflection(dry: float, grazing_rad: float = math.radians(3.0)) -> float:
    """The ground bounce's reflection coefficient on a wet road from the dry one: scaled by
    the water's Fresnel coefficient over the asphalt's at a typical bounce's grazing angle
    (3 degrees: the road at ~15 m from a 0.75 m high radar), at most 1."""
    return min(
        1.0, dry * fresnel_h(EPS_WATER_77GHZ, grazing_rad) / fresnel_h(EPS_ASPHALT, grazing_rad)
    )
