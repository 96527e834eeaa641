"""The numpy side of the GPU passes' contract with gpu_shaders/: the frame's
uniform block (frame), the node and index textures' texel layout
(node_textures) and model-to-world transforms (transforms). Pure numpy like
core/: the bpy side that uploads and draws is blender/gpu_renderer.py."""
