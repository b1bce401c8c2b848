// Floor of the hall, baked per texel: receives the shadows of the columns, the pedestal and the
// statue and the light they and the back wall bounce (PRT material 0: the "floor and wall"
// simulation, with the other objects as blockers). SHOrder(4) Spectral(1) is 3 x 16 = 48
// coefficients: 12 four-channel texture targets.
/*PRT
PrtReceiver0 SHOrder(4) Rays(512) Bounces(2) Spectral(1) DiffuseCoef("tFloorAlbedo")
             TexTargets("tFloorPRT0", "tFloorPRT1", "tFloorPRT2", "tFloorPRT3",
                        "tFloorPRT4", "tFloorPRT5", "tFloorPRT6", "tFloorPRT7",
                        "tFloorPRT8", "tFloorPRT9", "tFloorPRT10", "tFloorPRT11")
             Dilation(2)
*/

texture tFloorAlbedo;

float4 main(float2 uv : TEXCOORD0) : COLOR { return 0; }
