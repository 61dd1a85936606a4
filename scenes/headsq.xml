<!-- The real 12-bit CT head (Kitware vtk-js headsq, see ../../shared/data/README.md),
     64 x 64 x 93 voxels with spacing 3.2 x 3.2 x 1.5: the box is 1 x 1 x 0.681,
     which tfmedium derives from the file and the cube below repeats.
     Override the path with -D volume=/path/to/headsq.nrrd. -->
<scene version="3.0.0">
    <default name="volume" value="../../shared/data/headsq.nrrd"/>
    <default name="tf" value="tf/ct_skin_bone.json"/>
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
            <lookat origin="-1.3, -1.7, 0.1" target="0.5, 0.5, 0.34" up="0, 0, -1"/>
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
        <integer name="bits" value="12"/>
    </medium>

    <shape type="cube">
        <transform name="to_world">
            <!-- applied in this order: [-1, 1]^3 -> [0, 1]^3 -> the 1 x 1 x 0.681 box -->
            <scale value="0.5"/>
            <translate value="0.5, 0.5, 0.5"/>
            <scale value="1, 1, 0.68115"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="volume"/>
    </shape>
</scene>
