<?xml version="1.0" encoding="utf-8"?>
<!-- A lumo_cooktorrance sphere under one point light, seen by an orthographic camera
     along -z. The light sits at distance 5 from the centre, at `light_angle` degrees
     from the viewing direction (+z), turned about the y axis and raised by `light_y`,
     so that its distance, and the irradiance it gives, is the same at every angle.
     The specular highlight lies where the
     normal is the half vector, where V.H = cos(light_angle / 2): an angle of 160
     degrees puts it near the rim at V.H = 0.17, near grazing, where Fresnel reveals
     eta. $kd, $ks, $roughness, $eta, the model's options, the light and the integrator
     ($integrator: lumo_whitted, or Mitsuba's path for another renderer's image) are scene
     parameters (`[scene.set]` or a target's `set` in a fit file). -->
<scene version="3.0.0">
    <default name="kd" value="0.2, 0.3, 0.6"/>
    <default name="ks" value="0.6"/>
    <default name="roughness" value="0.2"/>
    <default name="eta" value="1.5"/>
    <default name="convention" value="cook1982"/>
    <default name="distribution" value="beckmann"/>
    <default name="fresnel" value="exact"/>
    <default name="masking" value="vcavity"/>
    <default name="light_angle" value="30"/>
    <default name="light_y" value="0.5"/>
    <default name="intensity" value="25"/>
    <default name="resolution" value="64"/>
    <default name="spp" value="4"/>
    <default name="integrator" value="lumo_whitted"/>

    <integrator type="$integrator"/>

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

    <shape type="sphere" id="sphere">
        <ref id="mat"/>
    </shape>

    <emitter type="point" id="light">
        <transform name="to_world">
            <translate z="5"/>
            <rotate y="1" angle="$light_angle"/>
            <translate y="$light_y"/>
        </transform>
        <rgb name="intensity" value="$intensity"/>
    </emitter>
</scene>
