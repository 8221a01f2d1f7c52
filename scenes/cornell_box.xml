<?xml version="1.0" encoding="utf-8"?>
<!-- Mitsuba's own Cornell box (`mi.cornell_box()`) as XML, under its path tracer `prb`
     (`$integrator`: `prb`, `path` or `lumo_whitted`): five diffuse walls, two boxes and
     an area light in the ceiling, a perspective camera, a Gaussian pixel filter
     (`$filter`) and the independent sampler. The large box is white diffuse, or, with
     `large_box = "conductor"`, rough aluminium (GGX, `$alpha`). $red, $radiance and
     the sizes are scene parameters (`[scene.set]` or a target's `set` in a fit file). -->
<scene version="3.0.0">
    <default name="integrator" value="prb"/>
    <default name="max_depth" value="8"/>
    <default name="resolution" value="128"/>
    <default name="spp" value="16"/>
    <default name="filter" value="gaussian"/>
    <default name="red" value="0.570068, 0.0430135, 0.0443706"/>
    <default name="radiance" value="18.387, 13.9873, 6.75357"/>
    <default name="large_box" value="white"/>
    <default name="alpha" value="0.2"/>

    <integrator type="$integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="39.3077"/>
        <string name="fov_axis" value="smaller"/>
        <float name="near_clip" value="0.001"/>
        <float name="far_clip" value="100"/>
        <transform name="to_world">
            <matrix value="-1 0 0 0  0 1 0 0  0 0 -1 3.9  0 0 0 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$resolution"/>
            <integer name="height" value="$resolution"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="$filter"/>
        </film>
    </sensor>

    <bsdf type="diffuse" id="white">
        <rgb name="reflectance" value="0.885809, 0.698859, 0.666422"/>
    </bsdf>
    <bsdf type="diffuse" id="green">
        <rgb name="reflectance" value="0.105421, 0.37798, 0.076425"/>
    </bsdf>
    <bsdf type="diffuse" id="red">
        <rgb name="reflectance" value="$red"/>
    </bsdf>
    <bsdf type="roughconductor" id="conductor">
        <string name="material" value="Al"/>
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="$alpha"/>
    </bsdf>

    <shape type="rectangle" id="light">
        <ref id="white"/>
        <transform name="to_world">
            <matrix value="0.23 0 0 0  0 0 -0.19 0.99  0 0.19 0 0.01  0 0 0 1"/>
        </transform>
        <emitter type="area" id="light_emitter">
            <rgb name="radiance" value="$radiance"/>
        </emitter>
    </shape>
    <shape type="rectangle" id="floor">
        <ref id="white"/>
        <transform name="to_world">
            <matrix value="1 0 0 0  0 0 1 -1  0 -1 0 0  0 0 0 1"/>
        </transform>
    </shape>
    <shape type="rectangle" id="ceiling">
        <ref id="white"/>
        <transform name="to_world">
            <matrix value="1 0 0 0  0 0 -1 1  0 1 0 0  0 0 0 1"/>
        </transform>
    </shape>
    <shape type="rectangle" id="back">
        <ref id="white"/>
        <transform name="to_world">
            <matrix value="1 0 0 0  0 1 0 0  0 0 1 -1  0 0 0 1"/>
        </transform>
    </shape>
    <shape type="rectangle" id="green-wall">
        <ref id="green"/>
        <transform name="to_world">
            <matrix value="0 0 -1 1  0 1 0 0  1 0 0 0  0 0 0 1"/>
        </transform>
    </shape>
    <shape type="rectangle" id="red-wall">
        <ref id="red"/>
        <transform name="to_world">
            <matrix value="0 0 1 -1  0 1 0 0  -1 0 0 0  0 0 0 1"/>
        </transform>
    </shape>
    <shape type="cube" id="small-box">
        <ref id="white"/>
        <transform name="to_world">
            <matrix value="0.286891 0 -0.0877115 0.335  0 0.3 0 -0.7  0.0877115 0 0.286891 0.38  0 0 0 1"/>
        </transform>
    </shape>
    <shape type="cube" id="large-box">
        <ref id="$large_box"/>
        <transform name="to_world">
            <matrix value="0.28491 0 0.0939491 -0.33  0 0.61 0 -0.4  -0.0939491 0 0.28491 -0.28  0 0 0 1"/>
        </transform>
    </shape>
</scene>
