"""The simulated plant: truth physics of the Chaser and the tumbling Target, hardware stand-ins
(propulsion modules, IMU, HazCam, localization), the JEM workspace checks and the sim clock.

Imports only `interfaces`. Entry points: `sim_plant.plant.Plant` (the composed components,
no I/O), `sim_plant.main:main` (`rdv plant`), `sim_plant.bench:main` (`rdv bench plant`).
See sim_plant/README.md.
"""
