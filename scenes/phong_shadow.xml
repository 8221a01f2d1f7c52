<?xml version="1.0" encoding="utf-8"?>
<!-- A lumo_phong pebble resting on a floor under one point light, which casts its
     shadow there; a perspective camera looks down at them from the front. The pebble
     is scenes/meshes/pebble.ply (a unit sphere of 840 faces with vertex normals)
     scaled to 1.2 x 0.9 x 0.7 (z up) and turned; the floor, z = 0, is a matte
     lumo_phong (ks 0) of `floor_kd`. $ks, $n, $kd, the light's place and intensity
     are scene parameters (`[scene.set]` or a target's `set` in a fit file). -->
<scene version="3.0.0">
    <default name="ks" value="0.4"/>
    <default name="n" value="40"/>
    <default name="kd" value="0.6, 0.3, 0.2"/>
    <default name="floor_kd" value="0.5, 0.5, 0.5"/>
    <default name="light_x" value="1.5"/>
    <default name="light_y" value="-1"/>
    <default name="light_z" value="3"/>
    <default name="intensity" value="20"/>
    <default name="resolution" value="64"/>
    <default name="spp" value="4"/>

    <integrator type="lumo_whitted"/>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, -5.5, 4" target="0, 0, 0.3" up="0, 0, 1"/>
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

    <bsdf type="lumo_phong" id="mat">
        <rgb name="kd" value="$kd"/>
        <float name="ks" value="$ks"/>
        <float name="n" value="$n"/>
    </bsdf>

    <bsdf type="lumo_phong" id="floor_mat">
        <rgb name="kd" value="$floor_kd"/>
        <float name="ks" value="0"/>
    </bsdf>

    <shape type="ply" id="pebble">
        <string name="filename" value="meshes/pebble.ply"/>
        <transform name="to_world">
            <scale x="1.2" y="0.9" z="0.7"/>
            <rotate z="1" angle="25"/>
            <translate z="0.68"/>
        </transform>
        <ref id="mat"/>
    </shape>

    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <scale x="4" y="4"/>
        </transform>
        <ref id="floor_mat"/>
    </shape>

    <emitter type="point" id="light">
        <point name="position" x="$light_x" y="$light_y" z="$light_z"/>
        <rgb name="intensity" value="$intensity"/>
    </emitter>
</scene>
