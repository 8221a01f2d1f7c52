<?xml version="1.0" encoding="utf-8"?>
<!-- A lumo_phong sphere whose kd and ks are bitmap textures, read at the sphere's uv
     (u the azimuth, v the polar angle), seen by an orthographic camera under one point
     light: the camera sees the half of the texels facing it, and the rest of the map
     is unobserved. $kd_map and $ks_map are the textures' files
     (scenes/textures/make_maps.py writes the defaults), $n the exponent, the light's
     position $light_x, $light_y, $light_z. -->
<scene version="3.0.0">
    <default name="kd_map" value="textures/phong_kd.exr"/>
    <default name="ks_map" value="textures/phong_ks.exr"/>
    <default name="n" value="20"/>
    <default name="light_x" value="2"/>
    <default name="light_y" value="2"/>
    <default name="light_z" value="4"/>
    <default name="intensity" value="25"/>
    <default name="resolution" value="96"/>
    <default name="spp" value="4"/>

    <integrator type="lumo_whitted"/>

    <sensor type="orthographic">
        <transform name="to_world">
            <scale x="1.1" y="1.1"/>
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

    <shape type="sphere" id="sphere">
        <ref id="mat"/>
    </shape>

    <emitter type="point" id="light">
        <point name="position" x="$light_x" y="$light_y" z="$light_z"/>
        <rgb name="intensity" value="$intensity"/>
    </emitter>
</scene>
