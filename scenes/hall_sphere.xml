<?xml version="1.0" encoding="utf-8"?>
<!-- A lumo_hall glass sphere (radius 1 at the origin) before a smooth textured backdrop
     (a diffuse 8 x 8 rectangle at z = -3 with scenes/textures/backdrop.exr, bilinearly
     filtered), seen by a perspective camera from +z and rendered by lumo_whitted's ray
     tree (max_depth 6: the backdrop's lit texture through the sphere needs 4).
     Two point lights: `back`, between the sphere and the backdrop, lights the backdrop where
     it is seen through the sphere (no shadow falls there) and gives the sphere's transmitted
     highlight; `front`, on the camera's side above and to the left, gives the reflected
     highlight, and its intensity is 0 by default so that the sphere's shadow on the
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

    <shape type="sphere" id="sphere">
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
