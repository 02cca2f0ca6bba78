"""FBG shape sensing and tip-force estimate (paper §IV and §VI-D, and beyond).

Modules: :mod:`~core.fbg.strain` (wavelengths ↔ strain, temperature), :mod:`~core.fbg.stations`
(eq. 37 per station, dropped stations), :mod:`~core.fbg.integrate` (interpolation and
integration, eqs. 38–40), :mod:`~core.fbg.model_fit` (rigid-link load fit, tip force),
:mod:`~core.fbg.synthetic` (strains a backbone would give), :mod:`~core.fbg.reconstruct`
(the three methods behind one call).
"""

from core.fbg.integrate import BackboneGrid as BackboneGrid
from core.fbg.integrate import ShapeEstimate as ShapeEstimate
from core.fbg.model_fit import ModelEstimates as ModelEstimates
from core.fbg.model_fit import ModelReconstructor as ModelReconstructor
from core.fbg.reconstruct import METHODS as METHODS
from core.fbg.reconstruct import LoopSensor as LoopSensor
from core.fbg.reconstruct import Reconstruction as Reconstruction
from core.fbg.reconstruct import Reconstructor as Reconstructor
from core.fbg.reconstruct import axial_force_N as axial_force_N
from core.fbg.stations import StationEstimates as StationEstimates
from core.fbg.stations import StationFit as StationFit
from core.fbg.strain import strain_to_wavelengths_nm as strain_to_wavelengths_nm
from core.fbg.strain import wavelengths_to_strain_ue as wavelengths_to_strain_ue
from core.fbg.synthetic import station_curvature_chain as station_curvature_chain
from core.fbg.synthetic import station_curvature_cosserat as station_curvature_cosserat
from core.fbg.synthetic import synthetic_strains_ue as synthetic_strains_ue
