# UR10e, standard DH exactly as Universal Robots publishes it.
name: ur10e
convention: standard
source: >-
  Universal Robots, "DH parameters for calculations of kinematics and dynamics" (UR10e table:
  d1=180.7, a2=-612.7, a3=-571.55, d4=174.15, d5=119.85, d6=116.55 mm; alpha = 90,0,0,90,-90,0 deg;
  masses 7.369, 13.051, 3.989, 2.1, 1.98, 0.615 kg).
joints:
  - {alpha_deg: 90,  a_mm: 0,       d_mm: 180.7,  theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 7.369}
  - {alpha_deg: 0,   a_mm: -612.7,  d_mm: 0,      theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 13.051}
  - {alpha_deg: 0,   a_mm: -571.55, d_mm: 0,      theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 3.989}
  - {alpha_deg: 90,  a_mm: 0,       d_mm: 174.15, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 2.1}
  - {alpha_deg: -90, a_mm: 0,       d_mm: 119.85, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 1.98}
  - {alpha_deg: 0,   a_mm: 0,       d_mm: 116.55, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 0.615}
