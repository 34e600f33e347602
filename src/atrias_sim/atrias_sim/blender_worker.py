"""Runs inside Blender (`blender -b --factory-startup --python blender_worker.py -- JOBS.json`).

Imports nothing but Blender's own modules: Debian's Blender has its own Python. The job file is
written by `atrias_sim.blender_render`: render settings and a list of scene descriptions, each
with the PNG it goes to. One Blender process renders many scenes; the scene is built once and
moved per job. A job whose PNG exists is skipped (resume). Each finished PNG is written under a
temporary name and renamed, so a killed worker leaves no half-written picture.
"""

import json
import os
import sys

import bpy

STONE_SLOTS = 8


def _image_node(nodes, links, path, mapping_vector, projection="BOX"):
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.load(path, check_existing=True)
    tex.projection = projection
    tex.projection_blend = 0.25
    tex.interpolation = "Cubic"
    links.new(mapping_vector, tex.inputs["Vector"])
    return tex


class Scene:
    def __init__(self, settings):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.scene = bpy.context.scene
        self.settings = settings
        r = self.scene.render
        r.engine = "CYCLES"
        r.resolution_x = r.resolution_y = settings["render_size"]
        r.resolution_percentage = 100
        r.image_settings.file_format = "PNG"
        r.image_settings.color_mode = "RGB"
        r.image_settings.color_depth = "8"
        r.threads_mode = "FIXED"
        r.threads = settings["threads"]
        c = self.scene.cycles
        c.device = "CPU"
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.max_bounces, c.diffuse_bounces, c.glossy_bounces = 4, 2, 1
        c.transmission_bounces = c.volume_bounces = c.transparent_max_bounces = 0
        c.caustics_reflective = c.caustics_refractive = False
        self.scene.world = bpy.data.worlds.new("sky")
        self.scene.world.use_nodes = True
        self.background = self.scene.world.node_tree.nodes["Background"]

        camera_data = bpy.data.cameras.new("torso_camera")
        camera_data.sensor_fit = "VERTICAL"
        camera_data.clip_start, camera_data.clip_end = 0.05, 60.0
        self.camera = bpy.data.objects.new("torso_camera", camera_data)
        self.scene.collection.objects.link(self.camera)
        self.scene.camera = self.camera

        sun_data = bpy.data.lights.new("sun", "SUN")
        self.sun = bpy.data.objects.new("sun", sun_data)
        self.scene.collection.objects.link(self.sun)

        bpy.ops.mesh.primitive_plane_add(size=1.0)
        self.ground = bpy.context.active_object
        self.ground.scale = (80.0, 80.0, 1.0)
        self.stones = []
        for _ in range(STONE_SLOTS):
            bpy.ops.mesh.primitive_cube_add(size=1.0)
            self.stones.append(bpy.context.active_object)
        self.ground_material = bpy.data.materials.new("ground")
        self.stone_material = bpy.data.materials.new("stone")
        self.ground.data.materials.append(self.ground_material)
        for stone in self.stones:
            stone.data.materials.append(self.stone_material)

    @staticmethod
    def _empty_node_tree(material):
        """(nodes, links, output node) of the material's node tree, emptied."""
        material.use_nodes = True
        nodes, links = material.node_tree.nodes, material.node_tree.links
        nodes.clear()
        return nodes, links, nodes.new("ShaderNodeOutputMaterial")

    def _photo_material(self, material, surface):
        """A photo texture mapped in world units (box projection), a bump from its brightness."""
        nodes, links, out = self._empty_node_tree(material)
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
        coords = nodes.new("ShaderNodeNewGeometry")
        mapping = nodes.new("ShaderNodeMapping")
        tile = surface["tile_m"]
        mapping.inputs["Scale"].default_value = (1.0 / tile[0], 1.0 / tile[1], 1.0 / tile[0])
        mapping.inputs["Rotation"].default_value = (0.0, 0.0, surface["rotation_rad"])
        mapping.inputs["Location"].default_value = (surface["offset"][0], surface["offset"][1], 0.0)
        links.new(coords.outputs["Position"], mapping.inputs["Vector"])
        tex = _image_node(nodes, links, surface["texture"], mapping.outputs["Vector"])
        hue = nodes.new("ShaderNodeHueSaturation")
        hue.inputs["Hue"].default_value = 0.5 + surface["hue_shift"]
        hue.inputs["Saturation"].default_value = surface["saturation"]
        hue.inputs["Value"].default_value = surface["value"]
        links.new(tex.outputs["Color"], hue.inputs["Color"])
        links.new(hue.outputs["Color"], bsdf.inputs["Base Color"])
        bump = nodes.new("ShaderNodeBump")
        bump.inputs["Strength"].default_value = surface["bump"]
        bump.inputs["Distance"].default_value = 0.01
        links.new(tex.outputs["Color"], bump.inputs["Height"])
        links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
        bsdf.inputs["Roughness"].default_value = surface["roughness"]
        bsdf.inputs["Specular"].default_value = surface["specular"]
        links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])

    def _mask_material(self, material, value):
        nodes, links, out = self._empty_node_tree(material)
        emission = nodes.new("ShaderNodeEmission")
        emission.inputs["Color"].default_value = (value, value, value, 1.0)
        links.new(emission.outputs["Emission"], out.inputs["Surface"])

    def apply(self, job):
        d = job["scene"]
        cam = d["camera"]
        self.camera.data.angle = cam["fovy_rad"]  # vertical, the picture is square
        rotation = cam["rotation"]  # columns: the camera's x right, y up, z backward (MuJoCo's = Blender's)
        matrix = [[rotation[i][0], rotation[i][1], rotation[i][2], cam["position"][i]] for i in range(3)]
        matrix.append([0.0, 0.0, 0.0, 1.0])
        from mathutils import Matrix

        self.camera.matrix_world = Matrix(matrix)
        self.ground.location = (cam["position"][0], cam["position"][1], 0.0)
        for slot, stone in zip(self.stones, d["stones"] + [None] * STONE_SLOTS):
            if stone is None:
                slot.hide_render = True
                continue
            slot.hide_render = False
            slot.location = stone["center"]
            slot.scale = stone["size"]
        mode = job.get("mode", "photo")
        if mode == "mask":
            self._mask_material(self.ground_material, 0.0)
            self._mask_material(self.stone_material, 1.0)
            self.background.inputs["Strength"].default_value = 0.0
            self.sun.data.energy = 0.0
            self.scene.cycles.samples = 1
            self.scene.cycles.pixel_filter_type = "BOX"
            self.scene.cycles.filter_width = 0.01
            self.scene.view_settings.view_transform = "Standard"
            self.scene.view_settings.look = "None"
            self.scene.view_settings.exposure = 0.0
            self.scene.cycles.seed = 0
            return
        self._photo_material(self.ground_material, d["ground"])
        self._photo_material(self.stone_material, d["stone"])
        sun = d["sun"]
        direction = sun["direction"]  # from the sun towards the scene
        # A sun lamp shines along its local -z: aim -z at `direction`.
        from mathutils import Vector

        self.sun.rotation_euler = Vector(direction).to_track_quat("-Z", "Y").to_euler()
        self.sun.data.energy = sun["strength"]
        self.sun.data.color = sun["colour"]
        self.sun.data.angle = sun["angle_rad"]
        self.sun.data.cycles.cast_shadow = sun["shadows"]
        sky = d["sky"]
        self.background.inputs["Color"].default_value = (*sky["colour"], 1.0)
        self.background.inputs["Strength"].default_value = sky["strength"]
        self.scene.view_settings.view_transform = d["view_transform"]
        self.scene.view_settings.look = "None"
        self.scene.view_settings.exposure = d["exposure"]
        self.scene.cycles.samples = self.settings["samples"]
        self.scene.cycles.pixel_filter_type = "BLACKMAN_HARRIS"
        self.scene.cycles.filter_width = 1.5
        self.scene.cycles.seed = d["seed"]

    def render(self, job):
        self.apply(job)
        target = job["out"]
        partial = target + ".part.png"
        self.scene.render.filepath = partial
        bpy.ops.render.render(write_still=True)
        os.replace(partial, target)


def main():
    args = sys.argv[sys.argv.index("--") + 1:]
    with open(args[0]) as handle:
        spec = json.load(handle)
    scene = Scene(spec["settings"])
    done = 0
    for job in spec["jobs"]:
        if os.path.exists(job["out"]):
            continue
        scene.render(job)
        done += 1
        print(f"ATRIAS_BLENDER_DONE {job['out']}", flush=True)
    print(f"ATRIAS_BLENDER_FINISHED {done}", flush=True)


if __name__ == "__main__":
    main()
