// The two banners on the back wall, a glTF with a morph target (meshes/banners.glb): the talk's
// BindFrame. Each receiver material is simulated with the mesh posed at its keyframe of the
// glTF's animation, at rest (frame 0, PRT material 14) and blown by the wind (frame 1, 15);
// the scene file's `blend` keys [[14], [15]] and its track blend the two at run time, the
// drawn positions with them. Indoor: lit by the torches, blocked only by the pedestal and the
// statue.
/*PRT
PrtReceiver14 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cCloth) BindFrame(0)
PrtReceiver15 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cCloth) BindFrame(1)
*/

float3 cCloth <string UIWidget = "Color";> = {0.62, 0.1, 0.08};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
