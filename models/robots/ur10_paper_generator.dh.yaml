# UR10 as the reference study's simulation generator had it (SPEC §4): d1 = 128.0, a2 = -612.7,
# a3 = -571.6 mm instead of the printed 127.3 / -612.0 / -572.3. Used only to reproduce the study.
name: ur10_paper_generator
convention: modified
source: >-
  The reference study's simulation generator (SPEC §4): its Table 1 with d1 = 128.0,
  a2 = -612.7, a3 = -571.6 mm; recovered by fitting the study's published simulated poses.
  Masses: Universal Robots, "DH parameters for calculations of kinematics and dynamics".
joints:
  - {alpha_deg: 0,   a_mm: 0,      d_mm: 128.0, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 7.1}
  - {alpha_deg: 90,  a_mm: 0,      d_mm: 0,     theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 12.7}
  - {alpha_deg: 0,   a_mm: -612.7, d_mm: 0,     theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 4.27}
  - {alpha_deg: 0,   a_mm: -571.6, d_mm: 163.9, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 2.0}
  - {alpha_deg: 90,  a_mm: 0,      d_mm: 115.7, theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 2.0}
  - {alpha_deg: -90, a_mm: 0,      d_mm: 92.2,  theta_deg: 0, lower_deg: -360, upper_deg: 360, mass_kg: 0.365}
