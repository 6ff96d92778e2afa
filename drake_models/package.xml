<?xml version="1.0"?>
<!-- Lets Drake resolve package://fliptosee_models/... offline:
     parser.package_map().AddPackageXml("<repo>/drake_models/package.xml")
     (fliptosee.robot.models.add_models_package does exactly that). -->
<package format="2">
  <name>fliptosee_models</name>
  <version>0.1.0</version>
  <description>
    Primitive-geometry models of the FlipToSee regrasp station: UR10e arm, OnRobot RG6
    gripper, table and a Zivid 2-like depth camera housing.
  </description>
  <maintainer email="fliptosee@example.invalid">fliptosee</maintainer>
  <license>MIT</license>
</package>
