<?xml version="1.0" encoding="utf-8"?>
<!-- A lumo_phong square whose kd and ks are bitmap textures, filling the view of an
     orthographic camera, under one point light: every texel is seen. $kd_map and $ks_map
     are the textures' files (scenes/textures/make_maps.py writes the defaults), $n the
     exponent, $light_x and $light_y the light's position 2 units above the square. -->
<scene version="3.0.0">
    <default name="kd_map" value="textures/phong_kd.exr"/>
    <default name="ks_map" value="textures/phong_ks.exr"/>
    <default name="n" value="12"/>
    <default name="light_x" value="1"/>
    <default name="light_y" value="1"/>
    <default name="intensity" value="6"/>
    <default name="resolution" value="64"/>
    <default name="spp" value="4"/>

    <integrator type="lumo_whitted"/>

    <sensor type="orthographic">
        <transform name="to_world">
            <lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/>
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
        <texture type="bitmap" name="kd">
            <string name="filename" value="$kd_map"/>
            <boolean name="raw" value="true"/>
        </texture>
        <texture type="bitmap" name="ks">
            <string name="filename" value="$ks_map"/>
            <boolean name="raw" value="true"/>
        </texture>
        <float name="n" value="$n"/>
    </bsdf>

    <shape type="rectangle" id="square">
        <ref id="mat"/>
    </shape>

    <emitter type="point" id="light">
        <point name="position" x="$light_x" y="$light_y" z="2"/>
        <rgb name="intensity" value="$intensity"/>
    </emitter>
</scene>
