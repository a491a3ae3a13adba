# Virtual geometry of the Target: an Envisat-like body scaled to the JEM scene.
# Read by the plant (ray casting, truth collision) and by flight (planner collision model):
# two independent implementations of one shape. All poses are in T (Target body frame,
# origin at the Target centre of mass). Quaternions scalar last [x, y, z, w].
format_version: 1
name: envisat_like
frame: T
primitives:
  - name: bus                       # main body, long axis along x (smallest inertia axis of Envisat)
    type: box
    size_m: [0.50, 0.26, 0.26]      # [m] full edge lengths along x, y, z
    p_T_m: [0.0, 0.0, 0.0]          # [m] centre in T
    q_T: [0.0, 0.0, 0.0, 1.0]
  - name: panel_boom                # boom from the bus to the solar array
    type: cylinder
    radius_m: 0.015                 # [m]
    length_m: 0.10                  # [m] along the primitive's local z
    p_T_m: [-0.30, 0.0, 0.0]
    q_T: [0.0, 0.70710678, 0.0, 0.70710678]   # local z along T x
  - name: solar_panel               # large solar array beyond the -x end
    type: box
    size_m: [0.60, 0.30, 0.02]
    p_T_m: [-0.65, 0.0, 0.0]
    q_T: [0.0, 0.0, 0.0, 1.0]
  - name: antenna                   # dish antenna on the +z face
    type: cylinder
    radius_m: 0.10
    length_m: 0.03
    p_T_m: [0.10, 0.0, 0.145]
    q_T: [0.0, 0.0, 0.0, 1.0]
# The mating point, fixed in T: on the +x end of the bus, beyond the Chaser's radius. 0.60 m puts the
# HazCam (0.133 m ahead of the Chaser's centre) 0.22 m from the bus face, past its 0.2 m near clip: at
# 0.55 m a cloud there held 319 points (0.58 m: 23,687; ray cast, nominal geometry), so the Chaser's own
# navigation and the Target estimate went blind over the last centimetres and the hold.
p_T_MP_m: [0.60, 0.0, 0.0]          # [m]
# Chaser collision model used against this geometry (a sphere about its centre of mass).
chaser_radius_m: 0.20               # [m]
