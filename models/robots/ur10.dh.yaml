# UR10, modified (Craig) DH, as verified against the reference study's tables (SPEC §2).
# Masses: Universal Robots' published DH/dynamics page for the UR10 (kg, links 1..6).
name: ur10
convention: modified
source: >-
  Kinematics: the reference study's Table 1 in modified DH (equal to Universal Robots' published
  UR10 standard-DH table d1=127.3, a2=-612, a3=-572.3, d4=163.941, d5=115.7, d6=92.2 mm).
  Masses: Universal Robots, "DH parameters for calculations of kinematics and dynamics".
joints:
  - {alpha_deg: 0,   a_mm: 0,      d_mm: 127.3, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 7.1}
  - {alpha_deg: 90,  a_mm: 0,      d_mm: 0,     theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 12.7}
  - {alpha_deg: 0,   a_mm: -612.0, d_mm: 0,     theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 4.27}
  - {alpha_deg: 0,   a_mm: -572.3, d_mm: 163.9, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 2.0}
  - {alpha_deg: 90,  a_mm: 0,      d_mm: 115.7, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 2.0}
  - {alpha_deg: -90, a_mm: 0,      d_mm: 92.2,  theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 0.365}
