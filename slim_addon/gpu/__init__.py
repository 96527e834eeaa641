"""The numpy side of the GPU passes' contract with gpu_shaders/: the contract
itself (contract: uniform block, texel layout, injected constants, shader
variants), the frame's uniform values (frame), the node and index textures
(node_textures) and model-to-world transforms (transforms). Pure numpy like
core/: the bpy side that uploads and draws is blender/gpu_renderer.py."""
