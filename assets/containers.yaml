# Parametric storage furniture. Each variant is built in code (hms/containers.py) from these
# numbers: outer size in metres, board thickness, the named shelf slots (height of each board's
# top surface above the container's floor) and its materials (RGBA). Volume = width*depth*height.
# A slot's clearance runs up to the next board (or the roof).
containers:
  fridge:
    - {variant: white_tall, width: 0.70, depth: 0.66, height: 1.80, thickness: 0.04,
       slots: {lower_shelf: 0.30, middle_shelf: 0.72, upper_shelf: 1.14},
       carcass: [0.94, 0.94, 0.93, 1], interior: [0.97, 0.98, 0.99, 1], board: [0.80, 0.88, 0.92, 1]}
    - {variant: steel_wide, width: 0.80, depth: 0.70, height: 1.85, thickness: 0.045,
       slots: {lower_shelf: 0.32, middle_shelf: 0.74, upper_shelf: 1.16},
       carcass: [0.62, 0.64, 0.66, 1], interior: [0.92, 0.93, 0.94, 1], board: [0.75, 0.85, 0.90, 1]}
    - {variant: black_compact, width: 0.60, depth: 0.62, height: 1.50, thickness: 0.04,
       slots: {lower_shelf: 0.20, middle_shelf: 0.58, upper_shelf: 0.96},
       carcass: [0.12, 0.12, 0.13, 1], interior: [0.90, 0.90, 0.92, 1], board: [0.70, 0.80, 0.86, 1]}
  cabinet:
    - {variant: oak, width: 0.90, depth: 0.45, height: 1.20, thickness: 0.018,
       slots: {lower_shelf: 0.08, middle_shelf: 0.45, upper_shelf: 0.82},
       carcass: [0.66, 0.49, 0.31, 1], interior: [0.72, 0.56, 0.38, 1], board: [0.70, 0.53, 0.35, 1]}
    - {variant: white_laminate, width: 1.00, depth: 0.48, height: 1.40, thickness: 0.02,
       slots: {lower_shelf: 0.10, middle_shelf: 0.52, upper_shelf: 0.94},
       carcass: [0.93, 0.92, 0.89, 1], interior: [0.96, 0.95, 0.92, 1], board: [0.90, 0.89, 0.86, 1]}
    - {variant: walnut_low, width: 0.80, depth: 0.42, height: 1.00, thickness: 0.018,
       slots: {lower_shelf: 0.07, middle_shelf: 0.38, upper_shelf: 0.69},
       carcass: [0.38, 0.25, 0.16, 1], interior: [0.45, 0.31, 0.20, 1], board: [0.42, 0.28, 0.18, 1]}
  shelves:
    - {variant: pine_bookcase, width: 1.00, depth: 0.38, height: 1.60, thickness: 0.02,
       slots: {lower_shelf: 0.10, middle_shelf: 0.55, upper_shelf: 1.00},
       carcass: [0.85, 0.72, 0.52, 1], interior: [0.88, 0.76, 0.56, 1], board: [0.86, 0.74, 0.54, 1]}
    - {variant: grey_metal, width: 1.20, depth: 0.40, height: 1.80, thickness: 0.015,
       slots: {lower_shelf: 0.12, middle_shelf: 0.60, upper_shelf: 1.08},
       carcass: [0.45, 0.47, 0.50, 1], interior: [0.55, 0.57, 0.60, 1], board: [0.50, 0.52, 0.55, 1]}
    - {variant: black_cube, width: 0.80, depth: 0.36, height: 1.20, thickness: 0.02,
       slots: {lower_shelf: 0.05, middle_shelf: 0.43, upper_shelf: 0.81},
       carcass: [0.15, 0.15, 0.15, 1], interior: [0.20, 0.20, 0.20, 1], board: [0.18, 0.18, 0.18, 1]}
  pantry:
    - {variant: tall_white, width: 0.80, depth: 0.55, height: 2.00, thickness: 0.02,
       slots: {lower_shelf: 0.15, middle_shelf: 0.62, upper_shelf: 1.09},
       carcass: [0.95, 0.95, 0.95, 1], interior: [0.93, 0.92, 0.90, 1], board: [0.88, 0.86, 0.82, 1]}
    - {variant: birch_wide, width: 1.00, depth: 0.50, height: 2.10, thickness: 0.022,
       slots: {lower_shelf: 0.18, middle_shelf: 0.66, upper_shelf: 1.14},
       carcass: [0.82, 0.70, 0.55, 1], interior: [0.86, 0.75, 0.60, 1], board: [0.84, 0.72, 0.57, 1]}
    - {variant: blue_narrow, width: 0.65, depth: 0.52, height: 1.90, thickness: 0.02,
       slots: {lower_shelf: 0.14, middle_shelf: 0.60, upper_shelf: 1.06},
       carcass: [0.30, 0.42, 0.58, 1], interior: [0.90, 0.90, 0.88, 1], board: [0.85, 0.85, 0.83, 1]}
