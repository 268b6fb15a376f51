<!-- Inverted pendulum of thesis section 4.7.1 (m = 1 kg point mass, l = 0.5 m, b = 0.1 N m s/rad).
     Used for rendering only: the env integrates iocgym.core.pendulum.PendulumModel and poses this
     model from the state. The hinge angle is 0 when hanging down; upright is pi. -->
<mujoco model="inverted_pendulum">
  <compiler angle="radian"/>
  <option timestep="0.05" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="640" offheight="640"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.9 0.9 0.9" rgb2="0.8 0.8 0.8" width="64" height="64"/>
    <material name="grid" texture="grid" texrepeat="4 4"/>
  </asset>
  <worldbody>
    <geom name="backdrop" type="plane" size="1 1 0.01" pos="0 0.1 0" zaxis="0 -1 0" material="grid"/>
    <geom name="pivot_mount" type="cylinder" size="0.03 0.03" pos="0 0.03 0" zaxis="0 1 0" rgba="0.3 0.3 0.3 1"/>
    <body name="pole" pos="0 0 0">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.015" rgba="0.2 0.4 0.8 1" mass="0"/>
      <geom name="bob" type="sphere" pos="0 0 -0.5" size="0.05" rgba="0.85 0.3 0.2 1" mass="1"/>
    </body>
    <site name="goal" pos="0 0 0.5" size="0.02" rgba="0.2 0.8 0.2 0.6"/>
    <camera name="front" pos="0 -1.6 0" xyaxes="1 0 0 0 0 1" fovy="50"/>
  </worldbody>
</mujoco>
