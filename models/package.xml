<?xml version="1.0"?>
<package format="2">
  <name>gpfl_drake</name>
  <version>0.1.0</version>
  <description>
    The robot models that gpfl_drake ships (primitive visuals, no meshes; they load offline).
    Drake's PackageMap resolves package://gpfl_drake/... to this folder; each robot's sources and
    licences are recorded in the README.md beside its model file.
  </description>
  <license>BSD-3-Clause AND Apache-2.0</license>
</package>
