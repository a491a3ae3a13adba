# Astrobee facts for the Chaser: mass properties, the impeller propulsion modules (PMC), the IMU
# and the HazCam. Read by the plant (sim_plant: truth thrust model, sensors) and by flight (force
# allocation = the inverse of the thrust model below): two independent implementations of one model.
#
# Sources: NASA's astrobee repository (github.com/nasa/astrobee, Apache-2.0); each fact names its
# file. "phys_props" below is gnc/matlab/physical_props/abp_astrobee_physical_properties_init.m
# (commit e7cd5c3f, the version with the theoretical max nozzle angle active).
# Numbers are facts copied from there, converted to SI; formulas are written out in words below.
#
# Frames and conventions (docs/notation.md):
#   C = Chaser body frame = Astrobee body frame of the astrobee repository ("B" there):
#       origin at the centre of mass, +x forward (the HazCam face), +y towards propulsion
#       module 1 (PM1), +z completes the right-handed frame.
#   Quaternions scalar last [x, y, z, w].
#   Nozzle numbering: index 0..5 = PM1 nozzles 1..6, index 6..11 = PM2 nozzles 1..6, in the order
#   of the astrobee repository. Command vectors (12 nozzle openings) use this order.
format_version: 1
name: astrobee
frame: C

# ---------------------------------------------------------------------------------------------
# Mass properties (paper Section 2.2.3: "each have a mass of 9.58 kg and inertial parameters
# Ixx = 0.153, Iyy = 0.143, Izz = 0.162 kg m^2")
mass_kg: 9.58                        # [kg]
inertia_C_kgm2:                      # [kg m^2] about the centre of mass, expressed in C
  - [0.153, 0.0, 0.0]
  - [0.0, 0.143, 0.0]
  - [0.0, 0.0, 0.162]
# Paper Section 2.3.1 (NASA 2015 spec): force available per axis at the nominal impeller speed.
# Reference only; the thrust model below is what the plant applies (see force_check below).
paper_force_limits_C_N: [0.452, 0.216, 0.257]   # [N] per axis of C

# ---------------------------------------------------------------------------------------------
# Propulsion: 2 propulsion modules (PMs), each one impeller (blower) pressurising a plenum that
# exhausts through 6 nozzles whose flaps a servo opens.
propulsion:
  num_modules: 2
  nozzles_per_module: 6
  air_density_kgm3: 1.225            # [kg/m^3] ISS cabin air; phys_props const_air_density
  # PMC command / timing (astrobee/config/hw/pmc_actuator.config)
  control_rate_hz: 62.5              # [Hz] control_rate_hz: PMC command rate
  command_timeout_s: 2.0             # [s] max_timeout: "Maximum PMC time without control input";
                                     #     Astrobee then sends null_speed = 0 and null_nozzle_positions
                                     #     = 128 (mid PWM); the plant stand-in closes the nozzles (u = 0)
                                     #     and spins the impellers down to 0 rpm
  # Impeller speed set points (gnc/matlab/fsw_model/fam_force_allocation_module/
  # fam_force_allocation_module_init.m, fam_impeller_speeds = [2000; 2500; 2800] rpm), the
  # Astrobee flight modes quiet / nominal / aggressive.
  impeller_speeds_rpm: [2000.0, 2500.0, 2800.0]   # [rpm]
  nominal_impeller_speed_rpm: 2500.0 # [rpm] the "nominal" mode
  # Impeller (phys_props)
  impeller:
    diameter_m: 0.1397               # [m] abp_impeller_diameter = 5.5 in
    height_m: 0.04252468             # [m] abp_impeller_height = 1.6742 in (trailing edge height)
    # Fan curve: pressure coefficient Cp as a polynomial of the flow coefficient Cq,
    # Cp = sum_k cq2cp_poly[k] * Cq^(5-k)  (highest power first, MATLAB polyval order),
    # valid for 0 <= Cq <= max_cq. abp_impeller_eq_CQ2CP_poly, abp_impeller_eq_max_CQ.
    cq2cp_poly: [58.72, -45.013, 11.782, -2.1758, 0.1278, 0.0825]   # [-]
    max_cq: 0.33319                  # [-]
    axis_C: [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]   # [unit] per PM, abp_pm1/pm2_impeller_orientation
    # Leakage: with all nozzles closed a PM still leaks through this effective area
    # (abp_pm1_zero_thrust_area, abp_pm2_zero_thrust_area)
    zero_thrust_area_m2: [0.0044667, 0.0042273]   # [m^2] per PM
    # Spin-up (gnc/matlab/sim_model/veh_vehicle_model/bpm_blower_propulsion_module/
    # bpm_blower_propulsion_module_init.m): blower inertia and the motor's nominal torque
    # (Maxon EC45flat-30W). Their ratio bounds the spin-up acceleration.
    rotor_inertia_kgm2: 0.001        # [kg m^2] bpm_impeller_inertia
    motor_nominal_torque_Nm: 0.0555  # [N m] bpm_imp_nom_torque
    speed_controller_period_s: 0.016 # [s] bpm_imp_ctl_ts
  # Nozzle flap geometry (phys_props), same for all nozzles
  nozzle_geometry:
    flap_count: 2                    # [-] abp_nozzle_flap_count: flaps per nozzle
    flap_length_m: 0.01359662        # [m] abp_nozzle_flap_length = 0.5353 in
    intake_height_m: 0.01309116      # [m] abp_nozzle_intake_height = 0.5154 in
    outlet_height_m: 0.01070864      # [m] abp_nozzle_out_height = 0.4216 in
    min_open_angle_rad: 0.27366763   # [rad] abp_nozzle_min_open_angle = 15.68 deg (closed)
    max_open_angle_rad: 1.39469899   # [rad] abp_nozzle_max_open_angle = 79.91 deg (theoretical;
                                     #       phys_props also records 73.90 deg measured on P4E)
    gear_ratio: 0.5                  # [-] abp_nozzle_gear_ratio: servo angle = 0.5 * nozzle angle
    # Servo (MKS DS92A+) speed, bpm_servo_peak_speed = 0.058 s / 60 deg at 6 V
    # -> servo rate 1034 deg/s -> nozzle flap rate = servo rate / gear_ratio
    max_flap_rate_rad_s: 36.10       # [rad/s] nozzle flap angle rate limit
  # Per nozzle. p_C_m: nozzle position in C [m] (abp_PMx_P_nozzle_B_B, inches converted).
  # exhaust_dir_C: unit vector the air leaves along (abp_PMx_nozzle_orientations, "pointing
  # direction"); the force on the Chaser is along -exhaust_dir_C (the astrobee blower model
  # uses thrust2force = -orientation). width_m: abp_PMx_nozzle_widths. discharge_coeff: Cd,
  # abp_PMx_discharge_coeff ("determined via test").
  nozzles:
    - {name: Rx+, module: 0, p_C_m: [0.1524, 0.101854, -0.039624], exhaust_dir_C: [1, 0, 0], width_m: 0.127, discharge_coeff: 0.914971062}
    - {name: Rx-, module: 0, p_C_m: [-0.1524, 0.101854, 0.039624], exhaust_dir_C: [-1, 0, 0], width_m: 0.127, discharge_coeff: 0.755778254}
    - {name: Fy+, module: 0, p_C_m: [0.071882, 0.1524, 0.071882], exhaust_dir_C: [0, 1, 0], width_m: 0.07112, discharge_coeff: 0.940762925}
    - {name: Ay+, module: 0, p_C_m: [-0.071882, 0.1524, -0.071882], exhaust_dir_C: [0, 1, 0], width_m: 0.07112, discharge_coeff: 0.792109779}
    - {name: Rz+, module: 0, p_C_m: [-0.067564, 0.101854, 0.1524], exhaust_dir_C: [0, 0, 1], width_m: 0.07112, discharge_coeff: 0.92401881}
    - {name: Rz-, module: 0, p_C_m: [0.067564, 0.101854, -0.1524], exhaust_dir_C: [0, 0, -1], width_m: 0.07112, discharge_coeff: 0.930319765}
    - {name: Lx-, module: 1, p_C_m: [-0.1524, -0.101854, -0.039624], exhaust_dir_C: [-1, 0, 0], width_m: 0.127, discharge_coeff: 0.947114008}
    - {name: Lx+, module: 1, p_C_m: [0.1524, -0.101854, 0.039624], exhaust_dir_C: [1, 0, 0], width_m: 0.127, discharge_coeff: 0.764468916}
    - {name: Ay-, module: 1, p_C_m: [-0.071882, -0.1524, 0.071882], exhaust_dir_C: [0, -1, 0], width_m: 0.07112, discharge_coeff: 1.0}
    - {name: Fy-, module: 1, p_C_m: [0.071882, -0.1524, -0.071882], exhaust_dir_C: [0, -1, 0], width_m: 0.07112, discharge_coeff: 0.90480943}
    - {name: Lz+, module: 1, p_C_m: [0.067564, -0.101854, 0.1524], exhaust_dir_C: [0, 0, 1], width_m: 0.07112, discharge_coeff: 0.936555627}
    - {name: Lz-, module: 1, p_C_m: [-0.067564, -0.101854, -0.1524], exhaust_dir_C: [0, 0, -1], width_m: 0.07112, discharge_coeff: 0.893794766}
  # THE THRUST MODEL (as the astrobee blower model, bpm_blower_propulsion_module_prep.m and
  # blower_aerodynamics in the generated simulation code). For nozzle i of module k:
  #  1. Command opening u_i in [0, 1] (0 = closed, 1 = fully open) sets the flap angle
  #       theta_i = min_open_angle + u_i * (max_open_angle - min_open_angle)      [rad]
  #     (Astrobee's servo command is linear in angle the same way: PWM 0..255 <-> min..max angle.)
  #  2. Open area   A_i = flap_count * width_i * flap_length * (cos(min_open_angle) - cos(theta_i))  [m^2]
  #     Astrobee writes flap_count * width_i * (intake_height - flap_length * cos(theta_i)); the two
  #     differ by 2e-5 in of height (intake_height vs flap_length * cos(min_open_angle)); this form
  #     makes a closed nozzle exactly 0. A_i = flap_count * width_i * ~outlet_height at the max angle.
  #  3. Module effective area   A_k = zero_thrust_area_k + sum_{i in k} Cd_i * A_i            [m^2]
  #  4. Fan operating point: solve  A_k = Cq * D * h / sqrt(2 * Cp(Cq))  for Cq in [0, max_cq]
  #     (area increases monotonically with Cq there), take Cp = Cp(Cq).
  #  5. Plenum pressure   dP_k = Cp * rho * omega_k^2 * D^2      [Pa], omega_k impeller speed [rad/s]
  #  6. Nozzle thrust     T_i = 2 * Cd_i^2 * A_i * dP_k          [N]  (>= 0)
  #  7. Force on the Chaser  F_C = sum_i T_i * (-exhaust_dir_C_i)                            [N]
  #     Torque about the CoM tau_C = sum_i p_C_i x (T_i * (-exhaust_dir_C_i))                [N m]
  # force_check (computed by sim_plant/propulsion.py from the numbers above, reported in the
  # plant's tests and bench): maximum force along each +axis of C with all nozzles pushing that
  # way fully open, at 2500 rpm: [0.404, 0.257, 0.312] N; with zero net torque and zero force
  # off-axis (optimised over the 12 openings), +/- each axis: x 0.352/0.364, y 0.246/0.202,
  # z 0.311/0.315 N. At 2800 rpm: [0.506, 0.322, 0.392] N, and x 0.442/0.457, y 0.309/0.253,
  # z 0.390/0.396 N.
  # (The paper's [0.452, 0.216, 0.257] N is the 2015 specification, not this model.)

# ---------------------------------------------------------------------------------------------
# IMU: Epson M-G362PDC1 (gnc/matlab/sim_model/veh_vehicle_model/epson_imu_model/
# epson_imu_model_init.m), sampled at 62.5 Hz (description/description/urdf/sensor_imu.urdf.xacro
# update_rate). Continuous-time densities; a sample at period dt has white noise std
# density / sqrt(dt) and the bias random walk adds std bias_rw * sqrt(dt) per sample.
imu:
  rate_hz: 62.5                                 # [Hz]
  gyro_noise_density: 3.4907e-05                # [rad/s/sqrt(Hz)] epson_gyro_noise_density = 0.002 deg/s/sqrt(Hz)
  gyro_bias_random_walk: 1.4083e-06             # [rad/s^(3/2)] epson_gyro_sigma_u
  gyro_bias_instability: 1.4544e-05             # [rad/s] epson_gyro_bias_stab = 3 deg/h (reference)
  gyro_initial_bias: 1.7453e-03                 # [rad/s] epson_gyro_bias_ic = 0.1 deg/s per axis (reference)
  gyro_saturation: 2.618                        # [rad/s] epson_gyro_upper_sat = 150 deg/s
  accel_noise_density: 9.8067e-04               # [m/s^2/sqrt(Hz)] epson_accel_noise_density = 0.1 mg/sqrt(Hz)
  accel_bias_random_walk: 2.9238e-05           # [m/s^3/sqrt(Hz) = m/s^(5/2)] epson_accel_sigma_u
  accel_bias_instability: 9.8067e-04            # [m/s^2] epson_accel_bias_stab = 0.1 mg (reference)
  accel_saturation: 29.42                       # [m/s^2] epson_accel_upper_sat = 3000 mg
  # IMU frame I is taken aligned with C at the centre of mass (notation.md); Astrobee's
  # imu_transform (robots/sim.config) puts it at [0.0247, 0.0183, 0.0094] m (reference only).

# ---------------------------------------------------------------------------------------------
# HazCam: pmd pico flexx time-of-flight camera on the forward (+x) face.
hazcam:
  width_px: 224                      # [px] description/description/urdf/sensor_haz_cam.urdf.xacro
  height_px: 171                     # [px] same file
  hfov_rad: 1.0821                   # [rad] 62 deg horizontal field of view, same file
  vfov_rad: 0.7854                   # [rad] 45 deg vertical, pmd pico flexx datasheet (62 x 45 deg)
  # Pinhole model used by the plant's ray caster (pixel (u, v), u to the right, v down, centres
  # at integer coordinates): fx = (width/2)/tan(hfov/2), fy = (height/2)/tan(vfov/2),
  # cx = (width-1)/2, cy = (height-1)/2; ray in H = [(u-cx)/fx, (v-cy)/fy, 1].
  range_min_m: 0.2                   # [m] near clip, sensor_haz_cam.urdf.xacro
  range_max_m: 4.0                   # [m] far clip, same file
  frame_rate_hz: 5.0                 # [Hz] paper Section 4 (HazCam at 5 Hz)
  # Extrinsics T_CH: pose of H in C (astrobee/config/robots/sim.config haz_cam_transform,
  # marked "placeholder" there). H: +z boresight, +x right, +y down. R_CH maps H z to C +x.
  p_CH_m: [0.1328, 0.0362, -0.0826]  # [m]
  q_CH: [-0.5, 0.5, -0.5, 0.5]       # [x, y, z, w]
  # Reference: Astrobee's calibrated intrinsics for the sim haz_cam (robots/sim.config, also
  # marked placeholder): fx = 217.13, fy = 216.12, cx = 112.04, cy = 82.60 [px].
