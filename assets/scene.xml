<!-- The world around the Panda: floor, lights, the contact surface and the eye-to-hand camera.
     hvfc_viewer/plant.py attaches the robot (from example-robot-data's URDF) at the origin and
     sets the surface's pose, stiffness and friction and the camera's pose, field of view and
     resolution from the scene parameters (hvfc_viewer/scene.py); the values here are
     placeholders. Collision filter: world geoms contype=1 conaffinity=2, robot geoms
     contype=2 conaffinity=1, so the robot touches the world but not itself. -->
<mujoco model="hvfc_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81" cone="elliptic"/>
  <visual>
    <global offwidth="640" offheight="480" azimuth="150" elevation="-25"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
    <rgba haze="0.15 0.25 0.35 1"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.30 0.33 0.36" rgb2="0.22 0.24 0.27"
             width="512" height="512" mark="edge" markrgb="0.4 0.42 0.45"/>
    <material name="floor" texture="grid" texrepeat="6 6" reflectance="0"/>
    <material name="surface" rgba="0.52 0.56 0.50 1" specular="0.1" shininess="0.1"/>
    <material name="marker" rgba="0.90 0.02 0.02 1" specular="0.05" shininess="0.05"/>
  </asset>
  <worldbody>
    <light name="key" pos="1.2 -0.6 2.5" dir="-0.4 0.2 -1" directional="true"
           diffuse="0.55 0.55 0.55" specular="0.1 0.1 0.1" castshadow="false"/>
    <light name="fill" pos="-1.0 1.0 2.0" dir="0.4 -0.4 -1" directional="true"
           diffuse="0.25 0.25 0.25" specular="0 0 0" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor" group="0"
          contype="1" conaffinity="2" condim="3"/>
    <body name="surface" pos="0.6 0.2 0.25">
      <geom name="surface" type="box" size="0.3 0.3 0.005" pos="0 0 -0.005" material="surface"
            group="0" contype="1" conaffinity="2" condim="1"/>
    </body>
    <camera name="eth_camera" mode="fixed" pos="1.5 0.6 1.3" fovy="45"/>
  </worldbody>
</mujoco>
