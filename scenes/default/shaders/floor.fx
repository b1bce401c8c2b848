// Floor of the hall, baked per texel, the talk's indoor/outdoor receiver: two receiver
// materials, one simulation each. PRT material 0 (outdoor): the walls, the roof, the columns,
// the pedestal and the statue block the sky and the sun, which reach the floor through the open
// front and the skylights; two bounces gather the light they reflect. PRT material 1 (indoor):
// only the pedestal and the statue block, so the torches inside the hall light the floor
// unhindered by the walls they stand by. SHOrder(4) Spectral(1) is 3 x 16 = 48 coefficients:
// 12 four-channel texture targets per material.
/*PRT
PrtReceiver0 SHOrder(4) Rays(512) Bounces(2) Spectral(1) DiffuseCoef("tFloorAlbedo")
             TexTargets("tFloorOutPRT0", "tFloorOutPRT1", "tFloorOutPRT2", "tFloorOutPRT3",
                        "tFloorOutPRT4", "tFloorOutPRT5", "tFloorOutPRT6", "tFloorOutPRT7",
                        "tFloorOutPRT8", "tFloorOutPRT9", "tFloorOutPRT10", "tFloorOutPRT11")
             Dilation(2)
PrtReceiver1 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef("tFloorAlbedo")
             TexTargets("tFloorInPRT0", "tFloorInPRT1", "tFloorInPRT2", "tFloorInPRT3",
                        "tFloorInPRT4", "tFloorInPRT5", "tFloorInPRT6", "tFloorInPRT7",
                        "tFloorInPRT8", "tFloorInPRT9", "tFloorInPRT10", "tFloorInPRT11")
             Dilation(2)
*/

texture tFloorAlbedo;

float4 main(float2 uv : TEXCOORD0) : COLOR { return 0; }
