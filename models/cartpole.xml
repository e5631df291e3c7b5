<!--
  Cartpole of McAllister & Rasmussen (NIPS 2017, Filtered PILCO), section 5.

  Physics (everything else in this file is visual only):
    cart   0.5 kg on an unlimited slider along world x, viscous damping b = 0.1 N s/m;
    pole   length l = 0.2 m, a 0.5 kg point mass at its tip (inertia 1e-12 kg m^2 about
           the tip: 5e-11 of m l^2; 1e-10 already shifts 2 s trajectories by ~3e-7);
    force  motor on the slider, gear 1, clipped to [-10, 10] N;
    gravity 9.82 m/s^2, RK4, timestep 1/300 s (10 sub-steps per 1/30 s control step),
    contacts disabled.
  Angle convention of the paper: theta = 0 upright, theta = pi hanging down, tip at
  (x_c - l sin(theta), l cos(theta)) in world (x, z). The hinge axis is -y for that sign.

  harness.env rewrites the elements named pole, tip, pole_rod, tip_ball and force when a
  TaskConfig overrides pole_length or force_limit; keep those names.
-->
<mujoco model="fpilco_cartpole">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.0033333333333333335" gravity="0 0 -9.82" integrator="RK4">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" width="256" height="256"
             rgb1="0.45 0.6 0.75" rgb2="0.08 0.1 0.15"/>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.16 0.2 0.25" rgb2="0.22 0.27 0.32"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="rail" rgba="0.55 0.55 0.6 1"/>
    <material name="cart" rgba="0.2 0.45 0.8 1"/>
    <material name="pole" rgba="0.85 0.6 0.25 1"/>
    <material name="tip" rgba="0.85 0.2 0.2 1"/>
    <material name="goal" rgba="0.2 0.8 0.3 0.5"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" mass="0"/>
  </default>

  <worldbody>
    <light name="key" pos="0 -2 3" dir="0 1 -1.5" diffuse="0.7 0.7 0.7" castshadow="true"/>
    <camera name="fixed" pos="0 -3.1 0.46" xyaxes="1 0 0 0 0.15 1" fovy="45"/>
    <geom name="floor" type="plane" pos="0 0 -0.3" size="4 2 0.05" material="floor"/>
    <geom name="rail" type="capsule" fromto="-3 0.03 0 3 0.03 0" size="0.01" material="rail"/>
    <site name="goal" type="sphere" pos="0 0 0.2" size="0.025" material="goal"/>

    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" limited="false" damping="0.1"/>
      <inertial pos="0 0 0" mass="0.5" diaginertia="1e-4 1e-4 1e-4"/>
      <geom name="cart_box" type="box" size="0.1 0.04 0.04" material="cart"/>

      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 -1 0" limited="false"/>
        <inertial pos="0 0 0.2" mass="0.5" diaginertia="1e-12 1e-12 1e-12"/>
        <geom name="pole_rod" type="capsule" fromto="0 -0.05 0 0 -0.05 0.2" size="0.008"
              material="pole"/>
        <geom name="tip_ball" type="sphere" pos="0 -0.05 0.2" size="0.02" material="tip"/>
        <site name="tip" pos="0 0 0.2" size="0.005"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="force" joint="slider" gear="1" ctrllimited="true" ctrlrange="-10 10"/>
  </actuator>
</mujoco>
