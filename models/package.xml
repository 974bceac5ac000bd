<?xml version="1.0"?>
<!-- Makes the project's model files addressable as package://ilc_admittance_models/...
     (register it with PackageMap.AddPackageXml); nothing here needs the internet. -->
<package format="2">
  <name>ilc_admittance_models</name>
  <version>0.1.0</version>
  <description>UR5 (CB3), multi-functional end-effector with F/T sensor, and switch-box models
    for the ILC admittance-control station.</description>
  <maintainer email="ilc-admittance@example.invalid">ilc-admittance project</maintainer>
  <license>BSD-3-Clause</license>
</package>
