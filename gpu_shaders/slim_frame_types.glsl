/* Per-frame uniforms of the SLIM passes, one std140 uniform buffer (`frame`).
 * Filled in float64 by slim_addon/blender/gpu_frame.py (keep the member
 * order in step with FRAME_FIELDS there). "Model" space is the model's own
 * space relative to its anchor (node centres are stored relative to it). */
struct SlimFrame {
  vec4 mvp_row0; /* rows of projection * model-view: model -> clip */
  vec4 mvp_row1;
  vec4 mvp_row2;
  vec4 mvp_row3;
  vec4 view_row0; /* rows 0, 1 of the model-view matrix: model -> view x, y */
  vec4 view_row1;
  vec4 depth_row; /* view depth (distance along the viewing direction) of a model point */
  vec4 ray_org0; /* ray origin (model) at NDC (x, y) = org0 + x orgx + y orgy */
  vec4 ray_orgx;
  vec4 ray_orgy;
  vec4 ray_dir0; /* unnormalized ray direction (model) = dir0 + x dirx + y diry */
  vec4 ray_dirx;
  vec4 ray_diry;
  vec4 cam_dir0; /* the same direction in camera space (shading) */
  vec4 cam_dirx;
  vec4 cam_diry;
  vec4 normal_row0; /* model normal -> camera normal (inverse transpose) */
  vec4 normal_row1;
  vec4 normal_row2;
  vec4 eye; /* xyz: eye (model); w: 1 perspective, 0 orthographic */
  vec4 gram; /* |R3|^2, R0.R3, R1.R3, |depth_row.xyz| (R = linear part of mvp rows) */
  vec4 bound_cross; /* |R0 x R3|^2, |R1 x R3|^2, largest singular value of the model-view, 0 */
  vec4 proj; /* P00, P02 (persp) or P03 (ortho), P11, P12 (persp) or P13 (ortho) */
  vec4 clip; /* near, far, depth-buffer range start, 1 / range length */
  vec4 viewport; /* width, height, bound margin in NDC x, y */
  vec4 counts; /* nodes per data row, index texture width, kappa, instance count */
  vec4 shading; /* mode (0 studio, 1 normal), 0, 0, 0 */
  vec4 base_color;
};
