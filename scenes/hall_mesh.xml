<?xml version="1.0" encoding="utf-8"?>
<!-- A lumo_hall glass mesh before a smooth textured backdrop: a smooth-shaded pebble,
     scenes/meshes/pebble.ply (a unit sphere of 840 faces with vertex normals, written by
     scenes/meshes/make_meshes.py) scaled to 1.25 x 0.85 x 0.95 and turned. The backdrop (a
     diffuse 8 x 8 rectangle at z = -3 with scenes/textures/backdrop.exr, bilinearly
     filtered), the camera and the lights are hall_sphere.xml's.
     Two point lights: `back`, between the pebble and the backdrop, lights the backdrop where
     it is seen through the pebble (no shadow falls there) and gives the pebble's transmitted
     highlight; `front`, on the camera's side above and to the left, gives the reflected
     highlight, and its intensity is 0 by default so that the pebble's shadow on the
     backdrop stays out of the eta fits. $eta, the Hall coefficients and the lights are
     scene parameters. -->
<scene version="3.0.0">
    <default name="eta" value="1.5"/>
    <default name="ks_mirror" value="0.1"/>
    <default name="kt_refract" value="0.9"/>
    <default name="kd" value="0, 0, 0"/>
    <default name="ks" value="0"/>
    <default name="n" value="50"/>
    <default name="kdt" value="0, 0, 0"/>
    <default name="kt" value="0"/>
    <default name="nt" value="50"/>
    <default name="back_x" value="0.6"/>
    <default name="back_y" value="0.8"/>
    <default name="back_z" value="-1.6"/>
    <default name="back_intensity" value="4"/>
    <default name="front_x" value="-3"/>
    <default name="front_y" value="3"/>
    <default name="front_z" value="3"/>
    <default name="front_intensity" value="0"/>
    <default name="max_depth" value="6"/>
    <default name="resolution" value="48"/>
    <default name="spp" value="1"/>

    <integrator type="lumo_whitted">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="0, 0, 6" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resolution"/>
            <integer name="height" value="$resolution"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="lumo_hall" id="glass">
        <float name="eta" value="$eta"/>
        <float name="ks_mirror" value="$ks_mirror"/>
        <float name="kt_refract" value="$kt_refract"/>
        <rgb name="kd" value="$kd"/>
        <float name="ks" value="$ks"/>
        <float name="n" value="$n"/>
        <rgb name="kdt" value="$kdt"/>
        <float name="kt" value="$kt"/>
        <float name="nt" value="$nt"/>
    </bsdf>

    <bsdf type="diffuse" id="backdrop">
        <texture type="bitmap" name="reflectance">
            <string name="filename" value="textures/backdrop.exr"/>
            <string name="filter_type" value="bilinear"/>
            <boolean name="raw" value="true"/>
        </texture>
    </bsdf>

    <shape type="ply" id="pebble">
        <string name="filename" value="meshes/pebble.ply"/>
        <transform name="to_world">
            <scale x="1.25" y="0.85" z="0.95"/>
            <rotate z="1" angle="25"/>
            <rotate x="1" angle="-20"/>
        </transform>
        <ref id="glass"/>
    </shape>

    <shape type="rectangle" id="wall">
        <transform name="to_world">
            <scale x="4" y="4"/>
            <translate z="-3"/>
        </transform>
        <ref id="backdrop"/>
    </shape>

    <emitter type="point" id="back">
        <point name="position" x="$back_x" y="$back_y" z="$back_z"/>
        <rgb name="intensity" value="$back_intensity"/>
    </emitter>

    <emitter type="point" id="front">
        <point name="position" x="$front_x" y="$front_y" z="$front_z"/>
        <rgb name="intensity" value="$front_intensity"/>
    </emitter>
</scene>
