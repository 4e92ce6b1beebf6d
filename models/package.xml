<?xml version="1.0"?>
<!-- Lets Drake's Parser resolve package://drake_calib_models/<file> to this directory
     (drake_calib.model.plant.make_parser registers it; no network needed). -->
<package format="2">
  <name>drake_calib_models</name>
  <version>0.1.0</version>
  <description>Robot (URDF, DH) and work-cell models of drake-calib.</description>
  <maintainer email="drake-calib@example.invalid">drake-calib</maintainer>
  <license>BSD-3-Clause</license>
</package>
