<?xml version="1.0" encoding="utf-8"?>
<!-- scenes/cooktorrance_teapot.xml with its roughness a bitmap texture ($roughness_map,
     read at the mesh's uv; scenes/textures/make_maps.py writes the default): the same
     teapot, camera and light (`light_angle` degrees about the vertical axis from the
     camera's side, raised by `light_z`). $kd, $ks, $eta and the model's options are
     scene parameters. -->
<scene version="3.0.0">
    <default name="kd" value="0.6, 0.3, 0.2"/>
    <default name="ks" value="0.6"/>
    <default name="roughness_map" value="textures/teapot_roughness.exr"/>
    <default name="eta" value="1.5"/>
    <default name="convention" value="cook1982"/>
    <default name="distribution" value="beckmann"/>
    <default name="fresnel" value="exact"/>
    <default name="masking" value="vcavity"/>
    <default name="light_angle" value="30"/>
    <default name="light_z" value="3"/>
    <default name="intensity" value="100"/>
    <default name="resolution" value="64"/>
    <default name="spp" value="4"/>

    <integrator type="lumo_whitted"/>

    <sensor type="orthographic">
        <transform name="to_world">
            <scale x="3.6" y="3.6"/>
            <lookat origin="0.2, -10, 3.5" target="0.2, 0, 1.5" up="0, 0, 1"/>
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

    <bsdf type="lumo_cooktorrance" id="mat">
        <rgb name="kd" value="$kd"/>
        <float name="ks" value="$ks"/>
        <texture type="bitmap" name="roughness">
            <string name="filename" value="$roughness_map"/>
            <boolean name="raw" value="true"/>
        </texture>
        <float name="eta" value="$eta"/>
        <string name="convention" value="$convention"/>
        <string name="distribution" value="$distribution"/>
        <string name="fresnel" value="$fresnel"/>
        <string name="masking" value="$masking"/>
    </bsdf>

    <shape type="ply" id="teapot">
        <string name="filename" value="meshes/teapot.ply"/>
        <ref id="mat"/>
    </shape>

    <emitter type="point" id="light">
        <transform name="to_world">
            <translate y="-10"/>
            <rotate z="1" angle="$light_angle"/>
            <translate x="0.2" z="$light_z"/>
        </transform>
        <rgb name="intensity" value="$intensity"/>
    </emitter>
</scene>
