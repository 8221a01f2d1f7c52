<?xml version="1.0" encoding="utf-8"?>
<!-- A lumo_cooktorrance teapot (z up, 6.2 x 4 x 3.2 units) under one point light,
     seen by an orthographic camera from -y, a little above. The mesh,
     scenes/meshes/teapot.ply, is written by scenes/meshes/make_meshes.py: a body of
     revolution with a lid and a knob, a handle (-x) and a spout (+x), with smooth vertex
     normals and texture coordinates. The light sits 10 units from the teapot's centre
     at `light_angle` degrees about the vertical axis from the camera's side, raised by
     `light_z`; at 160 degrees it lights the teapot from behind (152 degrees from the
     viewing direction, with the camera's elevation), and the highlights seen on the
     rims of the body, spout and handle are near grazing (V.H about 0.24).
     $kd, $ks, $roughness, $eta, the model's options and the light are scene
     parameters. -->
<scene version="3.0.0">
    <default name="kd" value="0.6, 0.3, 0.2"/>
    <default name="ks" value="0.6"/>
    <default name="roughness" value="0.2"/>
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
        <float name="roughness" value="$roughness"/>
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
