<!-- Marschner-Lobb test signal (64^3, generated in code) with a high-frequency comb TF.
     Generate the volume with preint.synthetic.ensure_generated("scenes/generated").
 -->
<scene version="3.0.0">
    <default name="volume" value="generated/marschner_lobb.npy"/>
    <default name="tf" value="tf/comb.json"/>
    <default name="classification" value="preint"/>
    <default name="step" value="1"/>
    <default name="table_size" value="256"/>  <!-- the table path; -D table_size=0: the defaults (the exact TF) -->
    <default name="res" value="256"/>
    <default name="spp" value="1"/>
    <default name="emission" value="true"/>

    <integrator type="preint">
        <string name="classification" value="$classification"/>
        <float name="step_size" value="$step"/>
        <integer name="table_size" value="$table_size"/>
        <boolean name="emission" value="$emission"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="1.7, -1.9, 2.2" target="0.5, 0.5, 0.45" up="0, 0, 1"/>
        </transform>
        <sampler type="stratified">
            <integer name="sample_count" value="$spp"/>
            <boolean name="jitter" value="false"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="constant">
        <rgb name="radiance" value="0.05, 0.05, 0.08"/>
    </emitter>

    <!-- declared here with an id: mi.traverse publishes it as volume.data, volume.tf_color, ... -->
    <medium type="tfmedium" id="volume">
        <string name="filename" value="$volume"/>
        <string name="transfer_function" value="$tf"/>
        
    </medium>

    <shape type="cube">
        <transform name="to_world">
            <!-- applied in this order: [-1, 1]^3 -> [0, 1]^3, the tfmedium's box -->
            <scale value="0.5"/>
            <translate value="0.5, 0.5, 0.5"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="volume"/>
    </shape>
</scene>
