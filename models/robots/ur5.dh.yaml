# UR5 (CB3), standard DH exactly as Universal Robots publishes it.
name: ur5
convention: standard
source: >-
  Universal Robots, "DH parameters for calculations of kinematics and dynamics" (UR5 table:
  d1=89.159, a2=-425, a3=-392.25, d4=109.15, d5=94.65, d6=82.3 mm; alpha = 90,0,0,90,-90,0 deg;
  masses 3.7, 8.393, 2.33, 1.219, 1.219, 0.1879 kg).
joints:
  - {alpha_deg: 90,  a_mm: 0,       d_mm: 89.159, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 3.7}
  - {alpha_deg: 0,   a_mm: -425.0,  d_mm: 0,      theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 8.393}
  - {alpha_deg: 0,   a_mm: -392.25, d_mm: 0,      theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 2.33}
  - {alpha_deg: 90,  a_mm: 0,       d_mm: 109.15, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 1.219}
  - {alpha_deg: -90, a_mm: 0,       d_mm: 94.65,  theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 1.219}
  - {alpha_deg: 0,   a_mm: 0,       d_mm: 82.3,   theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 0.1879}
