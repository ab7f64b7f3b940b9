<!--
  overseer: the paper's delivery cell as a MuJoCo world (written for this project; nothing downloaded).
  A walled first floor, a staircase up to a mezzanine (the second floor), a roller conveyor
  along the south wall and named sites for the cell's places.  The robot and the box are added
  by services/physics/world.py (the robot from models/robots/quadruped.xml).

  Frame: x east, y north, z up; the first floor is z = 0, its inner area x, y in [-5, 5].

  GEOM GROUPS (ray casts for height maps should use group 0 only):
    0  static building + static conveyor frame: floors, walls, stairs, mezzanine, railings,
       belt bed and side rails.  Walkable surfaces are named floor_* (floor_ground,
       floor_step_1..5, floor_mezzanine); everything else in group 0 is an obstacle.
    1  conveyor rollers (moving: hinge joints driven by velocity actuators)
    2  the robot (quadruped.xml)
    3  boxes (added by world.py)
    4  visual-only markers (contype 0; 1 mm thin discs on the floor at the goals)

  COLLISION BITS: static geoms contype 1 / conaffinity 1; rollers contype 2 / conaffinity 1
  (they touch boxes, whose conaffinity is 3, and the robot; they clear the frame by 1 cm, so
  they never touch it); robot contype 1 / conaffinity 0.

  KEY NUMBERS
    first floor ........ 10 x 10 m, walls 1.2 m high, 0.1 m thick
    staircase .......... 6 risers of 0.11 m, 5 treads of 0.32 m, 1.2 m wide between stepped side rails
                         (0.5 m above each tread),
                         x in [1.2, 2.4], first riser at y = 0.40, top riser at y = 2.0
    second floor ....... mezzanine top z = 0.66 m, x in [-5.0, 2.5], y in [2.0, 5.0],
                         railed (0.5 m, 0.08 m thick) on its open edges except at the head of the stairs
    conveyor ........... 20 rollers r = 0.03 m at 0.1 m pitch along y = -4.5, flow +x,
                         x in [-1.56, 0.4], belt top z = 0.275 m
                         = DOCK_TRAY_HEIGHT (0.26, services/physics/locomotion) + 0.015: the box leaves
                         the belt 1.5 cm above the docked robot's powered roller tray and clears its 6 mm
                         belt-side rim; world.py checks this and re-aligns the belt if the constant moves.
    sites (robot places are on the floor surface; their z axis is up, x axis = robot heading)
      robot_start .. (-3.0, -1.5, 0)  heading +x
      first_goal ... (0.64, -3.6, 0)  heading -y, 0.9 m in front of the dock
      dock ......... (0.64, -4.5, 0)  heading -y: the robot's right side at the belt's end,
                     its tray edge 0.05 m from the belt end (tray half width 0.19)
      second_goal .. (-2.0, 3.5, 0.66)
      box_spawn .... box centre on the belt near its start
      belt_end ..... top edge of the belt's discharge end
      stairs_foot, stairs_head  centre of the staircase before the first riser / after the last
-->
<mujoco model="paper_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <visual>
    <global offwidth="1600" offheight="1000" azimuth="120" elevation="-35"/>
    <quality shadowsize="4096" offsamples="8"/>
    <headlight ambient="0.28 0.28 0.28" diffuse="0.3 0.3 0.3" specular="0.1 0.1 0.1"/>
    <map znear="0.01" zfar="60" haze="0.2"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.62 0.74 0.88" rgb2="0.16 0.2 0.28" width="512" height="512"/>
    <texture name="tiles" type="2d" builtin="checker" rgb1="0.74 0.73 0.70" rgb2="0.64 0.63 0.60" width="256" height="256" mark="edge" markrgb="0.6 0.6 0.58"/>
    <material name="floor" texture="tiles" texrepeat="10 10" reflectance="0.03"/>
    <texture name="deck" type="2d" builtin="checker" rgb1="0.62 0.66 0.72" rgb2="0.58 0.62 0.68" width="256" height="256" mark="edge" markrgb="0.5 0.54 0.6"/>
    <material name="mezzanine" texture="deck" texrepeat="7.5 3" texuniform="false"/>
    <material name="wall" rgba="0.90 0.88 0.84 1"/>
    <material name="step_a" rgba="0.66 0.50 0.34 1"/>
    <material name="step_b" rgba="0.60 0.45 0.30 1"/>
    <material name="rail" rgba="0.30 0.42 0.55 1" specular="0.5" shininess="0.6"/>
    <material name="frame" rgba="0.22 0.24 0.27 1" specular="0.4"/>
    <material name="roller" rgba="0.78 0.79 0.82 1" specular="0.8" shininess="0.8"/>
  </asset>
  <default>
    <default class="static">
      <geom group="0" contype="1" conaffinity="1" friction="1.0 0.02 0.001" condim="3"/>
      <default class="walkable"/>
      <default class="wall"><geom material="wall"/></default>
      <default class="rail"><geom material="rail"/></default>
      <default class="frame"><geom material="frame"/></default>
    </default>
    <default class="roller">
      <geom type="capsule" group="1" contype="2" conaffinity="1" size="0.03 0.170" material="roller" friction="1.0 0.02 0.001" condim="3" mass="0.4"/>
      <joint type="hinge" axis="0 1 0" damping="0.002" armature="0.002"/>
      <velocity kv="2" forcerange="-4 4" ctrlrange="-30 30"/>
    </default>
    <default class="marker">
      <geom type="cylinder" group="4" contype="0" conaffinity="0" size="0.30 0.0005" mass="0"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" directional="true" castshadow="true" pos="0 0 10" dir="0.35 0.5 -1" diffuse="0.55 0.55 0.52" specular="0.15 0.15 0.15"/>
    <light name="fill" directional="true" castshadow="false" pos="0 0 10" dir="-0.4 -0.3 -1" diffuse="0.25 0.25 0.28" specular="0 0 0"/>
    <camera name="overview" pos="5.6 -8.6 8.2" xyaxes="0.8258 0.564 -0 -0.3591 0.5258 0.7711" fovy="45"/>
    <camera name="dock" pos="2.6 -2.4 1.6" xyaxes="-0.6983 0.7158 0 -0.2958 -0.2886 0.9106" fovy="45"/>
    <camera name="stairs" pos="4.6 -1.6 2.6" xyaxes="0.7311 0.6823 -0 -0.3224 0.3454 0.8813" fovy="45"/>

    <!-- first floor and outer walls -->
    <geom name="floor_ground" class="walkable" type="plane" size="5.0 5.0 0.1" material="floor"/>
    <geom name="wall_south" class="wall" type="box" pos="0 -5.05 0.6" size="5.1 0.05 0.6"/>
    <geom name="wall_north" class="wall" type="box" pos="0 5.05 0.6" size="5.1 0.05 0.6"/>
    <geom name="wall_west" class="wall" type="box" pos="-5.05 0 0.6" size="0.05 5 0.6"/>
    <geom name="wall_east" class="wall" type="box" pos="5.05 0 0.6" size="0.05 5 0.6"/>

    <!-- second floor: a mezzanine 0.66 m up, railed on its open edges except at the stairs -->
    <geom name="floor_mezzanine" class="walkable" type="box" pos="-1.25 3.5 0.33" size="3.75 1.5 0.33" material="mezzanine"/>
    <geom name="rail_mezzanine_south" class="rail" type="box" pos="-1.9 2.04 0.91" size="3.1 0.04 0.25"/>
    <geom name="rail_mezzanine_east" class="rail" type="box" pos="2.46 3.5 0.91" size="0.04 1.5 0.25"/>

    <!-- staircase: 6 risers of 0.11 m, treads of 0.32 m, between two side walls -->
    <geom name="floor_step_1" class="walkable" type="box" pos="1.8 0.56 0.055" size="0.6 0.16 0.055" material="step_b"/>
    <geom name="floor_step_2" class="walkable" type="box" pos="1.8 0.88 0.11" size="0.6 0.16 0.11" material="step_a"/>
    <geom name="floor_step_3" class="walkable" type="box" pos="1.8 1.2 0.165" size="0.6 0.16 0.165" material="step_b"/>
    <geom name="floor_step_4" class="walkable" type="box" pos="1.8 1.52 0.22" size="0.6 0.16 0.22" material="step_a"/>
    <geom name="floor_step_5" class="walkable" type="box" pos="1.8 1.84 0.275" size="0.6 0.16 0.275" material="step_b"/>
    <geom name="rail_stairs_west_1" class="rail" type="box" pos="1.16 0.56 0.305" size="0.04 0.16 0.305"/>
    <geom name="rail_stairs_east_1" class="rail" type="box" pos="2.44 0.56 0.305" size="0.04 0.16 0.305"/>
    <geom name="rail_stairs_west_2" class="rail" type="box" pos="1.16 0.88 0.36" size="0.04 0.16 0.36"/>
    <geom name="rail_stairs_east_2" class="rail" type="box" pos="2.44 0.88 0.36" size="0.04 0.16 0.36"/>
    <geom name="rail_stairs_west_3" class="rail" type="box" pos="1.16 1.2 0.415" size="0.04 0.16 0.415"/>
    <geom name="rail_stairs_east_3" class="rail" type="box" pos="2.44 1.2 0.415" size="0.04 0.16 0.415"/>
    <geom name="rail_stairs_west_4" class="rail" type="box" pos="1.16 1.52 0.47" size="0.04 0.16 0.47"/>
    <geom name="rail_stairs_east_4" class="rail" type="box" pos="2.44 1.52 0.47" size="0.04 0.16 0.47"/>
    <geom name="rail_stairs_west_5" class="rail" type="box" pos="1.16 1.84 0.525" size="0.04 0.16 0.525"/>
    <geom name="rail_stairs_east_5" class="rail" type="box" pos="2.44 1.84 0.525" size="0.04 0.16 0.525"/>

    <!-- conveyor: static frame (group 0) and driven rollers (group 1) -->
    <body name="belt" pos="0 -4.5 -0.02">
      <geom name="belt_bed" class="frame" type="box" pos="-0.58 0 0.215" size="0.98 0.21 0.01"/>
      <geom name="belt_rail_south" class="frame" type="box" pos="-0.58 -0.23 0.2275" size="0.98 0.02 0.0625"/>
      <geom name="belt_rail_north" class="frame" type="box" pos="-0.58 0.23 0.2275" size="0.98 0.02 0.0625"/>
      <geom name="belt_leg_00" class="frame" type="box" pos="-1.5 -0.23 0.0925" size="0.025 0.02 0.0725"/>
      <geom name="belt_leg_01" class="frame" type="box" pos="-1.5 0.23 0.0925" size="0.025 0.02 0.0725"/>
      <geom name="belt_leg_10" class="frame" type="box" pos="0.34 -0.23 0.0925" size="0.025 0.02 0.0725"/>
      <geom name="belt_leg_11" class="frame" type="box" pos="0.34 0.23 0.0925" size="0.025 0.02 0.0725"/>
      <body name="roller_00" pos="-1.53 0 0.265" childclass="roller"><joint name="roller_00"/><geom name="roller_00" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_01" pos="-1.43 0 0.265" childclass="roller"><joint name="roller_01"/><geom name="roller_01" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_02" pos="-1.33 0 0.265" childclass="roller"><joint name="roller_02"/><geom name="roller_02" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_03" pos="-1.23 0 0.265" childclass="roller"><joint name="roller_03"/><geom name="roller_03" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_04" pos="-1.13 0 0.265" childclass="roller"><joint name="roller_04"/><geom name="roller_04" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_05" pos="-1.03 0 0.265" childclass="roller"><joint name="roller_05"/><geom name="roller_05" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_06" pos="-0.93 0 0.265" childclass="roller"><joint name="roller_06"/><geom name="roller_06" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_07" pos="-0.83 0 0.265" childclass="roller"><joint name="roller_07"/><geom name="roller_07" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_08" pos="-0.73 0 0.265" childclass="roller"><joint name="roller_08"/><geom name="roller_08" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_09" pos="-0.63 0 0.265" childclass="roller"><joint name="roller_09"/><geom name="roller_09" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_10" pos="-0.53 0 0.265" childclass="roller"><joint name="roller_10"/><geom name="roller_10" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_11" pos="-0.43 0 0.265" childclass="roller"><joint name="roller_11"/><geom name="roller_11" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_12" pos="-0.33 0 0.265" childclass="roller"><joint name="roller_12"/><geom name="roller_12" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_13" pos="-0.23 0 0.265" childclass="roller"><joint name="roller_13"/><geom name="roller_13" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_14" pos="-0.13 0 0.265" childclass="roller"><joint name="roller_14"/><geom name="roller_14" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_15" pos="-0.03 0 0.265" childclass="roller"><joint name="roller_15"/><geom name="roller_15" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_16" pos="0.07 0 0.265" childclass="roller"><joint name="roller_16"/><geom name="roller_16" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_17" pos="0.17 0 0.265" childclass="roller"><joint name="roller_17"/><geom name="roller_17" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_18" pos="0.27 0 0.265" childclass="roller"><joint name="roller_18"/><geom name="roller_18" quat="0.7071068 0.7071068 0 0"/></body>
      <body name="roller_19" pos="0.37 0 0.265" childclass="roller"><joint name="roller_19"/><geom name="roller_19" quat="0.7071068 0.7071068 0 0"/></body>
    </body>

    <!-- the cell's places -->
    <site name="robot_start" pos="-3 -1.5 0" euler="0 0 0" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <site name="first_goal" pos="0.64 -3.6 0" euler="0 0 -1.5708" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <site name="dock" pos="0.64 -4.5 0" euler="0 0 -1.5708" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <site name="second_goal" pos="-2 3.5 0.66" euler="0 0 0" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <site name="box_spawn" pos="-1.31 -4.5 0.426" euler="0 0 0" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <site name="belt_end" pos="0.4 -4.5 0.275" euler="0 0 0" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <site name="stairs_foot" pos="1.8 -0.2 0" euler="0 0 1.5708" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <site name="stairs_head" pos="1.8 2.6 0.66" euler="0 0 1.5708" size="0.05" rgba="1 0.2 0.2 0.6"/>
    <geom name="marker_start" class="marker" pos="-3 -1.5 0.0005" rgba="0.25 0.5 0.9 0.55"/>
    <geom name="marker_first_goal" class="marker" pos="0.64 -3.6 0.0005" rgba="0.95 0.65 0.1 0.55"/>
    <geom name="marker_second_goal" class="marker" pos="-2 3.5 0.6605" rgba="0.2 0.75 0.3 0.6"/>
  </worldbody>

  <actuator>
    <velocity name="roller_00" joint="roller_00" class="roller"/>
    <velocity name="roller_01" joint="roller_01" class="roller"/>
    <velocity name="roller_02" joint="roller_02" class="roller"/>
    <velocity name="roller_03" joint="roller_03" class="roller"/>
    <velocity name="roller_04" joint="roller_04" class="roller"/>
    <velocity name="roller_05" joint="roller_05" class="roller"/>
    <velocity name="roller_06" joint="roller_06" class="roller"/>
    <velocity name="roller_07" joint="roller_07" class="roller"/>
    <velocity name="roller_08" joint="roller_08" class="roller"/>
    <velocity name="roller_09" joint="roller_09" class="roller"/>
    <velocity name="roller_10" joint="roller_10" class="roller"/>
    <velocity name="roller_11" joint="roller_11" class="roller"/>
    <velocity name="roller_12" joint="roller_12" class="roller"/>
    <velocity name="roller_13" joint="roller_13" class="roller"/>
    <velocity name="roller_14" joint="roller_14" class="roller"/>
    <velocity name="roller_15" joint="roller_15" class="roller"/>
    <velocity name="roller_16" joint="roller_16" class="roller"/>
    <velocity name="roller_17" joint="roller_17" class="roller"/>
    <velocity name="roller_18" joint="roller_18" class="roller"/>
    <velocity name="roller_19" joint="roller_19" class="roller"/>
  </actuator>
</mujoco>
